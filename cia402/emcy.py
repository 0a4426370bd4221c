"""CiA 301 emergency (EMCY) facts: the frame layout, the error codes by name, the error register.

Standard library only. The host decodes EMCY frames with these (``drivers.cia402.emcy``), the
simulated drive sends them (``virtual_bus``).
"""

from __future__ import annotations

import struct
from enum import IntEnum, IntFlag
from typing import Final

#: Error code u16, error register u8, five manufacturer-specific bytes (CiA 301 §7.2.7).
EMCY_FRAME: Final = struct.Struct("<HB5s")


class EmcyCode(IntEnum):
    """Exact emergency error codes of CiA 301 and CiA 402 (IEC 61800-7-201 annex)."""

    NO_ERROR = 0x0000
    GENERIC = 0x1000
    SHORT_CIRCUIT_INPUT = 0x2110
    OVER_CURRENT_DEVICE_INTERNAL = 0x2220
    CURRENT_OUTPUT_SIDE = 0x2300
    CONTINUOUS_OVER_CURRENT = 0x2310
    SHORT_CIRCUIT_MOTOR_SIDE = 0x2320
    MAINS_OVER_VOLTAGE = 0x3110
    MAINS_UNDER_VOLTAGE = 0x3120
    PHASE_FAILURE = 0x3130
    DC_LINK_OVER_VOLTAGE = 0x3210
    DC_LINK_UNDER_VOLTAGE = 0x3220
    EXCESS_AMBIENT_TEMPERATURE = 0x4110
    EXCESS_TEMPERATURE_DEVICE = 0x4210
    EXCESS_TEMPERATURE_DRIVE = 0x4310
    DEVICE_HARDWARE = 0x5000
    SUPPLY_LOW_VOLTAGE = 0x5112
    DATA_STORAGE = 0x5530
    DEVICE_SOFTWARE = 0x6000
    SOFTWARE_RESET = 0x6010
    PARAMETER_ERROR = 0x6320
    MOTOR_BLOCKED = 0x7121
    SENSOR = 0x7300
    INCREMENTAL_SENSOR_1 = 0x7305
    COMMUNICATION = 0x8100
    CAN_OVERRUN = 0x8110
    CAN_ERROR_PASSIVE = 0x8120
    HEARTBEAT_ERROR = 0x8130
    BUS_OFF_RECOVERED = 0x8140
    CAN_ID_COLLISION = 0x8150
    PDO_LENGTH_ERROR = 0x8210
    PDO_LENGTH_EXCEEDED = 0x8220
    SYNC_LENGTH = 0x8240
    RPDO_TIMEOUT = 0x8250
    FOLLOWING_ERROR = 0x8611
    EXTERNAL = 0x9000
    DEVICE_SPECIFIC = 0xFF00


#: The standard's name of each code.
ERROR_CODES: Final[dict[int, str]] = {
    EmcyCode.NO_ERROR: "error reset or no error",
    EmcyCode.GENERIC: "generic error",
    EmcyCode.SHORT_CIRCUIT_INPUT: "short circuit / earth leakage (input)",
    EmcyCode.OVER_CURRENT_DEVICE_INTERNAL: "continuous over-current (device internal)",
    EmcyCode.CURRENT_OUTPUT_SIDE: "current, device output side",
    EmcyCode.CONTINUOUS_OVER_CURRENT: "continuous over-current",
    EmcyCode.SHORT_CIRCUIT_MOTOR_SIDE: "short circuit / earth leakage (motor side)",
    EmcyCode.MAINS_OVER_VOLTAGE: "mains over-voltage",
    EmcyCode.MAINS_UNDER_VOLTAGE: "mains under-voltage",
    EmcyCode.PHASE_FAILURE: "phase failure",
    EmcyCode.DC_LINK_OVER_VOLTAGE: "DC link over-voltage",
    EmcyCode.DC_LINK_UNDER_VOLTAGE: "DC link under-voltage",
    EmcyCode.EXCESS_AMBIENT_TEMPERATURE: "excess ambient temperature",
    EmcyCode.EXCESS_TEMPERATURE_DEVICE: "excess temperature device",
    EmcyCode.EXCESS_TEMPERATURE_DRIVE: "excess temperature drive",
    EmcyCode.DEVICE_HARDWARE: "device hardware",
    EmcyCode.SUPPLY_LOW_VOLTAGE: "supply low voltage (U2)",
    EmcyCode.DATA_STORAGE: "data storage error",
    EmcyCode.DEVICE_SOFTWARE: "device software",
    EmcyCode.SOFTWARE_RESET: "software reset (watchdog)",
    EmcyCode.PARAMETER_ERROR: "parameter error",
    EmcyCode.MOTOR_BLOCKED: "motor blocked",
    EmcyCode.SENSOR: "sensor error",
    EmcyCode.INCREMENTAL_SENSOR_1: "incremental sensor 1 fault",
    EmcyCode.COMMUNICATION: "communication error",
    EmcyCode.CAN_OVERRUN: "CAN overrun (objects lost)",
    EmcyCode.CAN_ERROR_PASSIVE: "CAN in error passive mode",
    EmcyCode.HEARTBEAT_ERROR: "life guard error or heartbeat error",
    EmcyCode.BUS_OFF_RECOVERED: "recovered from bus off",
    EmcyCode.CAN_ID_COLLISION: "CAN-ID collision",
    EmcyCode.PDO_LENGTH_ERROR: "PDO not processed due to length error",
    EmcyCode.PDO_LENGTH_EXCEEDED: "PDO length exceeded",
    EmcyCode.SYNC_LENGTH: "unexpected SYNC data length",
    EmcyCode.RPDO_TIMEOUT: "RPDO timeout",
    EmcyCode.FOLLOWING_ERROR: "following error",
    EmcyCode.EXTERNAL: "external error",
    EmcyCode.DEVICE_SPECIFIC: "device specific",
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


def is_reset_code(code: int) -> bool:
    """True for 'error reset or no error' (codes 0x00xx): the device cleared its errors."""
    return code & 0xFF00 == 0


class ErrorRegister(IntFlag):
    """Bits of the error register 0x1001 (CiA 301), also byte 2 of an EMCY frame."""

    GENERIC = 1 << 0
    CURRENT = 1 << 1
    VOLTAGE = 1 << 2
    TEMPERATURE = 1 << 3
    COMMUNICATION = 1 << 4  #: overrun, error state
    DEVICE_PROFILE = 1 << 5
    MANUFACTURER = 1 << 7
