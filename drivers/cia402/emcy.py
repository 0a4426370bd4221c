"""EMCY frames: decoding and the CiA 301 / CiA 402 emergency error codes by name."""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Final

from drivers.errors import FrameError

#: Error code u16, error register u8, five manufacturer-specific bytes (CiA 301 §7.2.7).
_EMCY: Final = struct.Struct("<HB5s")

#: Exact codes of CiA 301 and CiA 402 (IEC 61800-7-201 annex) that drives report.
ERROR_CODES: Final[dict[int, str]] = {
    0x0000: "error reset or no error",
    0x1000: "generic error",
    0x2110: "short circuit / earth leakage (input)",
    0x2220: "continuous over-current (device internal)",
    0x2300: "current, device output side",
    0x2310: "continuous over-current",
    0x2320: "short circuit / earth leakage (motor side)",
    0x3110: "mains over-voltage",
    0x3120: "mains under-voltage",
    0x3130: "phase failure",
    0x3210: "DC link over-voltage",
    0x3220: "DC link under-voltage",
    0x4110: "excess ambient temperature",
    0x4210: "excess temperature device",
    0x4310: "excess temperature drive",
    0x5000: "device hardware",
    0x5112: "supply low voltage (U2)",
    0x5530: "data storage error",
    0x6000: "device software",
    0x6010: "software reset (watchdog)",
    0x6320: "parameter error",
    0x7121: "motor blocked",
    0x7300: "sensor error",
    0x7305: "incremental sensor 1 fault",
    0x8110: "CAN overrun (objects lost)",
    0x8120: "CAN in error passive mode",
    0x8130: "life guard error or heartbeat error",
    0x8140: "recovered from bus off",
    0x8150: "CAN-ID collision",
    0x8210: "PDO not processed due to length error",
    0x8220: "PDO length exceeded",
    0x8240: "unexpected SYNC data length",
    0x8250: "RPDO timeout",
    0x8611: "following error",
    0x9000: "external error",
    0xFF00: "device specific",
}

#: Fallback names by code prefix: (mask, value, name), most specific first.
_CODE_RANGES: Final = (
    (0xFF00, 0x2100, "current, on device input side"),
    (0xFF00, 0x2200, "current inside the device"),
    (0xFF00, 0x2300, "current, device output side"),
    (0xFF00, 0x3100, "mains voltage error"),
    (0xFF00, 0x3200, "voltage inside the device"),
    (0xFF00, 0x3300, "output voltage error"),
    (0xFF00, 0x4100, "ambient temperature error"),
    (0xFF00, 0x4200, "device temperature error"),
    (0xFF00, 0x4300, "drive temperature error"),
    (0xFF00, 0x6100, "internal software error"),
    (0xFF00, 0x6200, "user software error"),
    (0xFF00, 0x6300, "data set error"),
    (0xFF00, 0x7100, "motor error"),
    (0xFF00, 0x7300, "sensor error"),
    (0xFF00, 0x8100, "communication error"),
    (0xFF00, 0x8200, "protocol error"),
    (0xFF00, 0x8600, "position control error"),
    (0xF000, 0x0000, "error reset or no error"),
    (0xF000, 0x1000, "generic error"),
    (0xF000, 0x2000, "generic current error"),
    (0xF000, 0x3000, "generic voltage error"),
    (0xF000, 0x4000, "generic temperature error"),
    (0xF000, 0x5000, "device hardware error"),
    (0xF000, 0x6000, "device software error"),
    (0xF000, 0x7000, "additional modules error"),
    (0xF000, 0x8000, "monitoring error"),
    (0xF000, 0x9000, "external error"),
    (0xFF00, 0xF000, "additional functions error"),
    (0xFF00, 0xFF00, "device specific error"),
)


def error_code_name(code: int) -> str:
    """The name of an emergency error code.

    :param code: 16-bit error code (bytes 0–1 of an EMCY frame).
    :returns: the exact name when the code is a standard one, else the name of its
        range (e.g. ``generic temperature error`` for 0x4999), else ``unknown error``.
    """
    name = ERROR_CODES.get(code)
    if name is not None:
        return name
    for mask, value, range_name in _CODE_RANGES:
        if code & mask == value:
            return range_name
    return "unknown error"


@dataclass(frozen=True)
class Emcy:
    """One decoded EMCY frame.

    :param node: node id that sent it (COB-ID − 0x80).
    :param code: 16-bit emergency error code.
    :param register: error register (0x1001) at the time of the error.
    :param vendor: the five manufacturer-specific bytes.
    """

    node: int
    code: int
    register: int
    vendor: bytes

    @property
    def name(self) -> str:
        """Name of :attr:`code` (see :func:`error_code_name`)."""
        return error_code_name(self.code)

    @property
    def is_reset(self) -> bool:
        """True for 'error reset or no error' (codes 0x00xx): the drive cleared its errors."""
        return self.code & 0xFF00 == 0

    def describe(self) -> str:
        """One line for an event, e.g. ``EMCY 0x2310 continuous over-current (register 0x03)``."""
        return f"EMCY 0x{self.code:04X} {self.name} (register 0x{self.register:02X})"


def decode_emcy(node: int, data: bytes | bytearray) -> Emcy:
    """Decode the data of an EMCY frame.

    :param node: node id the frame came from.
    :param data: the frame's data, exactly 8 bytes.
    :raises FrameError: when the data is not 8 bytes long.
    """
    if len(data) != _EMCY.size:
        raise FrameError(f"node {node}: EMCY of {len(data)} bytes, expected {_EMCY.size}")
    code, register, vendor = _EMCY.unpack(data)
    return Emcy(node, code, register, vendor)
