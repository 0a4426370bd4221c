"""CANopen CiA 402 drives, host side: bring-up, the cyclic torque path, faults and shutdown.

The gateway uses :class:`DriveGroup` with one :class:`JointConfig` per joint and a
:class:`DriveSettings`; the modules below it are usable on their own.
"""

from drivers.cia402.drive import Health, HealthStatus, Reason
from drivers.cia402.group import DriveGroup
from drivers.cia402.settings import DriveSettings, JointConfig
from drivers.cia402.units import JointUnits

__all__ = [
    "DriveGroup",
    "DriveSettings",
    "Health",
    "HealthStatus",
    "JointConfig",
    "JointUnits",
    "Reason",
]
