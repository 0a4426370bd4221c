"""Worst-case CAN bus load of a drive configuration.

A CAN 2.0A frame with n data bytes takes at most 55 + 10·n bit times on the bus
(:mod:`cia402.frames`). With the defaults, SYNC plus
two drives (TPDO1 8 bytes, RPDO1 4 bytes each) take 515 bit times of every 1 ms
period at 1 Mbit/s.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

from cia402.frames import MAX_DATA_LENGTH, worst_frame_bits
from drivers.cia402 import codec
from drivers.errors import BusLoadError, DriveConfigError

_HEARTBEAT_LENGTH: Final = 1
_SYNC_LENGTH: Final = 0


def frame_bits(data_length: int) -> int:
    """Worst-case bit times of one CAN 2.0A frame, interframe space included.

    :param data_length: data bytes, 0–8.
    :raises DriveConfigError: when ``data_length`` is outside 0–8.
    """
    if not 0 <= data_length <= MAX_DATA_LENGTH:
        raise DriveConfigError(f"a CAN frame carries 0–8 data bytes, got {data_length}")
    return worst_frame_bits(data_length)


@dataclass(frozen=True)
class BusLoad:
    """The load of one configuration.

    :param bits_per_period: worst-case bit times of the cyclic frames of one period.
    :param heartbeat_bits_per_s: worst-case bit times of all heartbeats per second.
    :param load: fraction of the bit rate in use, worst case.
    :param detail: what was counted, for messages.
    """

    bits_per_period: int
    heartbeat_bits_per_s: float
    load: float
    detail: str

    def __str__(self) -> str:
        return f"{self.load * 100:.1f} % worst case ({self.detail})"


def bus_load(
    drives: int,
    period_s: float,
    bitrate: int,
    tpdo2: bool = False,
    heartbeat_period_s: float | None = None,
) -> BusLoad:
    """The worst-case load of SYNC + per drive TPDO1 (+ TPDO2) + RPDO1 each period, plus heartbeats.

    :param drives: number of drives on the bus, ≥ 1.
    :param period_s: cycle period T, s, > 0.
    :param bitrate: bit rate, bit/s, > 0.
    :param tpdo2: whether every drive also sends TPDO2 (velocity).
    :param heartbeat_period_s: each drive's heartbeat producer period, s; None for no heartbeats.
    :raises DriveConfigError: when an argument is out of its domain.
    """
    if drives < 1:
        raise DriveConfigError(f"need at least one drive, got {drives}")
    if not period_s > 0.0:
        raise DriveConfigError(f"period must be > 0 s, got {period_s}")
    if bitrate <= 0:
        raise DriveConfigError(f"bit rate must be > 0 bit/s, got {bitrate}")
    per_drive = frame_bits(codec.TPDO1_LENGTH) + frame_bits(codec.RPDO1_LENGTH)
    if tpdo2:
        per_drive += frame_bits(codec.TPDO2_LENGTH)
    bits = frame_bits(_SYNC_LENGTH) + drives * per_drive
    heartbeat = 0.0
    if heartbeat_period_s is not None:
        if not heartbeat_period_s > 0.0:
            raise DriveConfigError(f"heartbeat period must be > 0 s, got {heartbeat_period_s}")
        heartbeat = drives * frame_bits(_HEARTBEAT_LENGTH) / heartbeat_period_s
    load = (bits / period_s + heartbeat) / bitrate
    pdos = "TPDO1+TPDO2+RPDO1" if tpdo2 else "TPDO1+RPDO1"
    detail = (
        f"SYNC + {drives} drive(s) × {pdos} = {bits} bit times per {period_s * 1e3:g} ms"
        f" at {bitrate} bit/s" + (" + heartbeats" if heartbeat_period_s is not None else "")
    )
    return BusLoad(bits, heartbeat, load, detail)


def check_bus_load(load: BusLoad, ceiling: float) -> None:
    """Refuse a configuration whose worst-case load is above ``ceiling``.

    :param load: from :func:`bus_load`.
    :param ceiling: highest acceptable load, fraction in (0, 1].
    :raises DriveConfigError: when ``ceiling`` is outside (0, 1].
    :raises BusLoadError: when the load is above the ceiling; the message says the figure.
    """
    if not 0.0 < ceiling <= 1.0:
        raise DriveConfigError(f"bus load ceiling must be in (0, 1], got {ceiling}")
    if load.load > ceiling:
        raise BusLoadError(load.load, ceiling, load.detail)
