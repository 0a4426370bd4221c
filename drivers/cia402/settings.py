"""What the driver is told: one :class:`JointConfig` per joint, one :class:`DriveSettings` per bus.

Both are frozen and validate themselves when built, raising
:class:`~drivers.errors.DriveConfigError` with a message naming the field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final, Literal

from cia402 import objects
from drivers.errors import DriveConfigError

OnFault = Literal["safe_stop", "reset"]
ON_FAULT_CHOICES: Final = ("safe_stop", "reset")


def _positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0.0):
        raise DriveConfigError(f"{name} must be finite and > 0, got {value!r}")


@dataclass(frozen=True)
class JointConfig:
    """One actuated joint and the drive behind it (DESIGN.md ``joints[]``).

    :param name: joint name, e.g. ``"left"``.
    :param node_id: CANopen node id of its drive, 1–127.
    :param counts_per_rev: motor encoder increments per motor revolution, > 0.
    :param gear_ratio: motor revolutions per output revolution, > 0.
    :param sign: +1 or −1 (direction of positive increments at the joint).
    :param offset: output-axis angle at increment 0, rad.
    :param torque_limit: output-axis torque limit, N·m, > 0 (eq. 30's τ_max,i).
    :param efficiency: gear efficiency in (0, 1]; 1.0 ignores it.
    :raises DriveConfigError: when a field is out of its domain.
    """

    name: str
    node_id: int
    counts_per_rev: int
    gear_ratio: float
    sign: int
    offset: float
    torque_limit: float
    efficiency: float = 1.0

    def __post_init__(self) -> None:
        where = f"joint {self.name!r}"
        if not objects.NODE_ID_MIN <= self.node_id <= objects.NODE_ID_MAX:
            raise DriveConfigError(f"{where}: node_id must be 1–127, got {self.node_id!r}")
        if isinstance(self.counts_per_rev, bool) or not isinstance(self.counts_per_rev, int):
            raise DriveConfigError(f"{where}: counts_per_rev must be an integer")
        if self.counts_per_rev <= 0:
            raise DriveConfigError(
                f"{where}: counts_per_rev must be > 0, got {self.counts_per_rev}"
            )
        _positive(f"{where}: gear_ratio", self.gear_ratio)
        if self.sign not in (1, -1):
            raise DriveConfigError(f"{where}: sign must be 1 or -1, got {self.sign!r}")
        if not math.isfinite(self.offset):
            raise DriveConfigError(f"{where}: offset must be finite, got {self.offset!r}")
        _positive(f"{where}: torque_limit", self.torque_limit)
        if not (math.isfinite(self.efficiency) and 0.0 < self.efficiency <= 1.0):
            raise DriveConfigError(
                f"{where}: efficiency must be in (0, 1], got {self.efficiency!r}"
            )


@dataclass(frozen=True)
class DriveSettings:
    """Settings shared by all drives on one bus.

    :param period_s: cycle period T, s (SYNC period; 0x60C2 interpolation period).
    :param eds_path: vendor EDS for the drives' object dictionary; None for the built-in one.
    :param tpdo2: also map TPDO2 (velocity actual 0x606C).
    :param heartbeat_period_s: heartbeat producer time written to 0x1017, s (whole ms).
    :param heartbeat_timeout_s: host declares a drive lost after this long without a heartbeat, s.
    :param sdo_timeout_s: timeout of one SDO transfer, s.
    :param bootup_timeout_s: wait for the boot-up message after NMT reset communication, s.
    :param step_timeout_s: wait for a statusword or mode to confirm a command, s.
    :param on_fault: ``"safe_stop"`` or ``"reset"`` (fault reset and re-enable).
    :param reset_retries: fault-reset attempts per fault episode before a safe stop, ≥ 0.
    :param bus_load_ceiling: refuse a configuration above this worst-case load, (0, 1].
    :param bitrate: CAN bit rate, bit/s.
    :param safe_stop_timeout_s: bound of the whole safe stop, bus-off waits included, s.
    :param safe_stop_sdo_timeout_s: wait for one SDO reply during the safe stop, s (short, so
        that every attempt of every step fits in ``safe_stop_timeout_s``).
    :param stop_sdo_attempts: SDO requests per safe-stop step before a node counts as not
        confirmed, ≥ 1 (a lost reply is retried).
    :param host_node_id: the host's node id; its heartbeat is 0x700 + this id.
    :param host_heartbeat_period_s: the host's heartbeat period, s (whole ms).
    :param consumer_heartbeat_s: 0x1016 consumer time written to every drive, s (whole ms,
        > the host period).
    :param abort_connection_option: 0x6007 written to every drive.
    :param allow_unprotected: accept a drive that refuses 0x1016 or 0x6007 (reported).
    :raises DriveConfigError: when a field is out of its domain.
    """

    period_s: float = 0.001
    eds_path: str | None = None
    tpdo2: bool = False
    heartbeat_period_s: float = 0.05
    heartbeat_timeout_s: float = 0.15
    sdo_timeout_s: float = 0.5
    bootup_timeout_s: float = 2.0
    step_timeout_s: float = 1.0
    on_fault: OnFault = "safe_stop"
    reset_retries: int = 3
    bus_load_ceiling: float = 0.8
    bitrate: int = 1_000_000
    safe_stop_timeout_s: float = 2.0
    safe_stop_sdo_timeout_s: float = 0.05
    stop_sdo_attempts: int = 3
    host_node_id: int = 127
    host_heartbeat_period_s: float = 0.1
    consumer_heartbeat_s: float = 0.3
    abort_connection_option: int = 3
    allow_unprotected: bool = False

    def __post_init__(self) -> None:
        for name in (
            "period_s",
            "safe_stop_timeout_s",
            "safe_stop_sdo_timeout_s",
            "host_heartbeat_period_s",
            "consumer_heartbeat_s",
            "heartbeat_period_s",
            "heartbeat_timeout_s",
            "sdo_timeout_s",
            "bootup_timeout_s",
            "step_timeout_s",
        ):
            _positive(name, getattr(self, name))
        heartbeat_ms = self.heartbeat_period_s * 1e3
        if abs(heartbeat_ms - round(heartbeat_ms)) > 1e-6 or not 1 <= round(heartbeat_ms) <= 65535:
            raise DriveConfigError(
                f"heartbeat_period_s must be a whole number of ms in 1–65535, "
                f"got {self.heartbeat_period_s!r}"
            )
        if self.heartbeat_timeout_s <= self.heartbeat_period_s:
            raise DriveConfigError(
                f"heartbeat_timeout_s ({self.heartbeat_timeout_s}) must exceed "
                f"heartbeat_period_s ({self.heartbeat_period_s})"
            )
        if self.on_fault not in ON_FAULT_CHOICES:
            raise DriveConfigError(
                f"on_fault must be one of {', '.join(ON_FAULT_CHOICES)}, got {self.on_fault!r}"
            )
        if self.reset_retries < 0:
            raise DriveConfigError(f"reset_retries must be >= 0, got {self.reset_retries}")
        if not 0.0 < self.bus_load_ceiling <= 1.0:
            raise DriveConfigError(
                f"bus_load_ceiling must be in (0, 1], got {self.bus_load_ceiling!r}"
            )
        if not objects.NODE_ID_MIN <= self.host_node_id <= objects.NODE_ID_MAX:
            raise DriveConfigError(f"host_node_id must be 1–127, got {self.host_node_id!r}")
        if not 1 <= self.consumer_heartbeat_ms <= 0xFFFF:
            raise DriveConfigError(
                f"consumer_heartbeat_s must be 1–65535 ms, got {self.consumer_heartbeat_s!r}"
            )
        if self.consumer_heartbeat_s <= self.host_heartbeat_period_s:
            raise DriveConfigError(
                f"consumer_heartbeat_s ({self.consumer_heartbeat_s}) must exceed "
                f"host_heartbeat_period_s ({self.host_heartbeat_period_s})"
            )
        if self.stop_sdo_attempts < 1:
            raise DriveConfigError(
                f"stop_sdo_attempts must be >= 1, got {self.stop_sdo_attempts}"
            )
        if self.bitrate <= 0:
            raise DriveConfigError(f"bitrate must be > 0, got {self.bitrate!r}")
        interpolation_period(self.period_s)

    @property
    def consumer_heartbeat_ms(self) -> int:
        """0x1016 consumer heartbeat time, ms."""
        return round(self.consumer_heartbeat_s * 1e3)

    @property
    def heartbeat_ms(self) -> int:
        """0x1017 producer heartbeat time, ms."""
        return round(self.heartbeat_period_s * 1e3)


def interpolation_period(period_s: float) -> tuple[int, int]:
    """0x60C2 (value, exponent) with value · 10^exponent s = ``period_s``.

    The exponent is −3 for whole milliseconds (T = 1 ms → (1, −3)), else the
    largest of −4 … −6 that makes the value a whole number ≤ 255.

    :param period_s: cycle period, s, > 0.
    :raises DriveConfigError: when no such pair exists.
    """
    for exponent in (-3, -4, -5, -6):
        value = period_s * 10.0 ** (-exponent)
        if abs(value - round(value)) < 1e-6 and 1 <= round(value) <= 255:
            return round(value), exponent
    raise DriveConfigError(
        f"period_s {period_s!r} cannot be written as 0x60C2 value (1–255) × 10^-3…10^-6 s"
    )
