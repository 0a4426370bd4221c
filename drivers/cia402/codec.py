"""The cyclic frames of DESIGN.md's CAN defaults, packed and unpacked directly.

Hot path: precompiled ``struct.Struct``\\ s, no ``canopen`` objects, encoding into a
caller's preallocated buffer. Every function is RT-safe and raises only
:class:`~drivers.errors.FrameError`.

- TPDO1, drive → host, COB-ID 0x180 + node, 8 bytes: statusword u16, position
  actual i32, torque actual i16;
- TPDO2, drive → host, COB-ID 0x280 + node, 4 bytes: velocity actual i32;
- RPDO1, host → drive, COB-ID 0x200 + node, 4 bytes: controlword u16, target torque i16.
"""

from __future__ import annotations

import struct
from typing import Final

from cia402 import objects
from drivers.errors import FrameError

TPDO1: Final = struct.Struct("<" + "".join(v.fmt[1:] for v in objects.TPDO1_ENTRIES))
TPDO2: Final = struct.Struct("<" + "".join(v.fmt[1:] for v in objects.TPDO2_ENTRIES))
RPDO1: Final = struct.Struct("<" + "".join(v.fmt[1:] for v in objects.RPDO1_ENTRIES))

TPDO1_LENGTH: Final = TPDO1.size  #: 8 bytes
TPDO2_LENGTH: Final = TPDO2.size  #: 4 bytes
RPDO1_LENGTH: Final = RPDO1.size  #: 4 bytes

_unpack_tpdo1 = TPDO1.unpack_from
_unpack_tpdo2 = TPDO2.unpack_from
_pack_rpdo1 = RPDO1.pack_into


def decode_tpdo1(data: bytes | bytearray) -> tuple[int, int, int]:
    """Decode TPDO1. RT-safe.

    :param data: the frame's data.
    :returns: (statusword 0x6041, position actual 0x6064 in increments, torque actual
        0x6077 in ‰ of rated torque).
    :raises FrameError: when ``data`` is not exactly 8 bytes.
    """
    if len(data) != TPDO1_LENGTH:
        raise FrameError(f"TPDO1 of {len(data)} bytes, expected {TPDO1_LENGTH}")
    result: tuple[int, int, int] = _unpack_tpdo1(data)
    return result


def decode_tpdo2(data: bytes | bytearray) -> int:
    """Decode TPDO2. RT-safe.

    :param data: the frame's data.
    :returns: velocity actual 0x606C, increments/s.
    :raises FrameError: when ``data`` is not exactly 4 bytes.
    """
    if len(data) != TPDO2_LENGTH:
        raise FrameError(f"TPDO2 of {len(data)} bytes, expected {TPDO2_LENGTH}")
    velocity: int = _unpack_tpdo2(data)[0]
    return velocity


def encode_rpdo1(controlword: int, permille: int, out: bytearray) -> None:
    """Encode RPDO1 into ``out`` (at least 4 bytes, allocated once by the caller). RT-safe.

    :param controlword: 0x6040, u16.
    :param permille: target torque 0x6071, ‰ of rated torque, int16.
    :param out: destination buffer; bytes 0–3 are written.
    :raises FrameError: when a value is out of its range or ``out`` is too short.
    """
    try:
        _pack_rpdo1(out, 0, controlword, permille)
    except struct.error as exc:
        raise FrameError(f"RPDO1 not encodable: {exc}") from exc
