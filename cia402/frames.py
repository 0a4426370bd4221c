"""Worst-case bit times of a CAN 2.0 frame on the bus (DESIGN.md, CAN defaults).

A frame with n data bytes takes at most 55 + 10·n bit times with an 11-bit id (80 + 10·n with
a 29-bit id): the frame's overhead, 8·n data bits, the worst-case bit stuffing and the 3-bit
interframe space. A remote frame carries no data. The driver's configured bus load, the
simulated bus's ``worst`` timing and the log's bus load all count with these.
"""

from __future__ import annotations

from typing import Final

STANDARD_FRAME_BITS: Final = 55  #: an 11-bit-id frame without data, worst case, IFS included
EXTENDED_FRAME_BITS: Final = 80  #: a 29-bit-id frame without data, worst case, IFS included
DATA_BYTE_BITS: Final = 10  #: one data byte with its worst-case stuff bits
MAX_DATA_LENGTH: Final = 8  #: data bytes of a classic CAN frame


def worst_frame_bits(data_length: int, *, extended: bool = False) -> int:
    """Worst-case bit times of one frame with ``data_length`` (0–8) data bytes."""
    return (EXTENDED_FRAME_BITS if extended else STANDARD_FRAME_BITS) + DATA_BYTE_BITS * data_length

#: Error-frame class bit of a bus-off (SocketCAN's linux/can/error.h ``CAN_ERR_BUSOFF``, in the
#: arbitration id of an error frame; python-can passes it through, the virtual bus sends it).
CAN_ERR_BUSOFF: Final = 0x00000040
#: Error-frame class bit of a controller restarted after a bus-off (``CAN_ERR_RESTARTED``).
CAN_ERR_RESTARTED: Final = 0x00000100
