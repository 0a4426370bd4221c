"""CiA 301 / CiA 402 names, each defined once (STYLE.md habit 9).

Object-dictionary entries the driver touches, COB-ID bases, NMT states and
commands, controlword commands, statusword bits and the statusword → state
decoding of CiA 402 (IEC 61800-7-201), and the modes of operation.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum, IntFlag
from typing import Final


@dataclass(frozen=True)
class ODVar:
    """One object-dictionary entry: where it is and how its value is laid out.

    :param index: 16-bit object index.
    :param subindex: 8-bit sub-index.
    :param fmt: ``struct`` format of the value, little-endian (CANopen byte order).
    :param name: human-readable name, used in events and errors.
    """

    index: int
    subindex: int
    fmt: str
    name: str

    @property
    def size(self) -> int:
        """Size of the value in bytes."""
        return struct.calcsize(self.fmt)

    @property
    def bits(self) -> int:
        """Size of the value in bits (the length field of a PDO mapping entry)."""
        return 8 * self.size

    @property
    def mapping_entry(self) -> int:
        """The 32-bit PDO mapping entry ``index << 16 | subindex << 8 | bits``."""
        return self.index << 16 | self.subindex << 8 | self.bits

    def label(self) -> str:
        """``0x6041 statusword`` or ``0x60C2:01 interpolation period value``."""
        if self.subindex:
            return f"0x{self.index:04X}:{self.subindex:02X} {self.name}"
        return f"0x{self.index:04X} {self.name}"


# --- CiA 301 communication objects -------------------------------------------------
DEVICE_TYPE: Final = ODVar(0x1000, 0, "<I", "device type")
ERROR_REGISTER: Final = ODVar(0x1001, 0, "<B", "error register")
CONSUMER_HEARTBEAT: Final = ODVar(0x1016, 1, "<I", "consumer heartbeat time 1")
HEARTBEAT_PRODUCER: Final = ODVar(0x1017, 0, "<H", "producer heartbeat time")

RPDO_COMM_BASE: Final = 0x1400  #: RPDO communication parameter of RPDO1; RPDOn at +n-1
RPDO_MAP_BASE: Final = 0x1600  #: RPDO mapping parameter of RPDO1
TPDO_COMM_BASE: Final = 0x1800  #: TPDO communication parameter of TPDO1
TPDO_MAP_BASE: Final = 0x1A00  #: TPDO mapping parameter of TPDO1
PDO_COMM_COB_ID: Final = 1  #: sub-index of the COB-ID in a PDO communication record
PDO_COMM_TRANSMISSION_TYPE: Final = 2  #: sub-index of the transmission type
PDO_MAP_COUNT: Final = 0  #: sub-index of the number of mapped entries

PDO_COB_ID_INVALID: Final = 1 << 31  #: COB-ID bit 31: PDO does not exist / is not valid
PDO_COB_ID_NO_RTR: Final = 1 << 30  #: COB-ID bit 30: no RTR allowed on this PDO
PDO_COB_ID_MASK: Final = 0x1FFFFFFF  #: COB-ID value bits (11-bit ids use the low 11)
TRANSMISSION_TYPE_SYNC: Final = 1  #: synchronous, every SYNC

# --- CiA 402 device profile objects ------------------------------------------------
ABORT_CONNECTION_OPTION: Final = ODVar(0x6007, 0, "<h", "abort connection option code")
CONTROLWORD: Final = ODVar(0x6040, 0, "<H", "controlword")
STATUSWORD: Final = ODVar(0x6041, 0, "<H", "statusword")
MODES_OF_OPERATION: Final = ODVar(0x6060, 0, "<b", "modes of operation")
MODES_OF_OPERATION_DISPLAY: Final = ODVar(0x6061, 0, "<b", "modes of operation display")
POSITION_ACTUAL: Final = ODVar(0x6064, 0, "<i", "position actual value")
VELOCITY_ACTUAL: Final = ODVar(0x606C, 0, "<i", "velocity actual value")
TARGET_TORQUE: Final = ODVar(0x6071, 0, "<h", "target torque")
MAX_TORQUE: Final = ODVar(0x6072, 0, "<H", "max torque")
RATED_TORQUE: Final = ODVar(0x6076, 0, "<I", "motor rated torque")
TORQUE_ACTUAL: Final = ODVar(0x6077, 0, "<h", "torque actual value")
INTERPOLATION_PERIOD_VALUE: Final = ODVar(0x60C2, 1, "<B", "interpolation time period value")
INTERPOLATION_PERIOD_INDEX: Final = ODVar(0x60C2, 2, "<b", "interpolation time index")
SUPPORTED_DRIVE_MODES: Final = ODVar(0x6502, 0, "<I", "supported drive modes")

DEVICE_PROFILE_402: Final = 402  #: low 16 bits of 0x1000 for a CiA 402 drive

# --- The PDO layout of DESIGN.md (CAN defaults) ------------------------------------
RPDO1_ENTRIES: Final = (CONTROLWORD, TARGET_TORQUE)
TPDO1_ENTRIES: Final = (STATUSWORD, POSITION_ACTUAL, TORQUE_ACTUAL)
TPDO2_ENTRIES: Final = (VELOCITY_ACTUAL,)

# --- COB-ID bases (predefined connection set, CiA 301) -----------------------------
COB_NMT: Final = 0x000
COB_SYNC: Final = 0x080
COB_EMCY: Final = 0x080  #: + node id
COB_TPDO1: Final = 0x180  #: + node id
COB_RPDO1: Final = 0x200
COB_TPDO2: Final = 0x280
COB_SDO_TX: Final = 0x580  #: server → client (response)
COB_SDO_RX: Final = 0x600  #: client → server (request)
COB_HEARTBEAT: Final = 0x700

NODE_ID_MIN: Final = 1
NODE_ID_MAX: Final = 127


class NmtState(IntEnum):
    """NMT state as carried by a heartbeat (bit 7, the toggle bit, masked off)."""

    BOOT_UP = 0x00
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F


class NmtCommand(IntEnum):
    """NMT command specifiers (byte 0 of a COB-ID 0x000 frame)."""

    START = 0x01
    STOP = 0x02
    ENTER_PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


class Command(IntEnum):
    """Controlword values of the CiA 402 device control commands used here.

    ``DISABLE_OPERATION`` and ``SWITCH_ON`` are the same word (0x0007); which one it
    is depends on the state the drive is in.
    """

    DISABLE_VOLTAGE = 0x0000
    QUICK_STOP = 0x0002
    SHUTDOWN = 0x0006
    SWITCH_ON = 0x0007
    DISABLE_OPERATION = 0x0007
    ENABLE_OPERATION = 0x000F
    FAULT_RESET = 0x0080  #: acts on the rising edge of bit 7


class StatusBit(IntFlag):
    """Statusword bits of CiA 402."""

    READY_TO_SWITCH_ON = 1 << 0
    SWITCHED_ON = 1 << 1
    OPERATION_ENABLED = 1 << 2
    FAULT = 1 << 3
    VOLTAGE_ENABLED = 1 << 4
    QUICK_STOP = 1 << 5  #: active low: 0 means a quick stop is in progress
    SWITCH_ON_DISABLED = 1 << 6
    WARNING = 1 << 7
    REMOTE = 1 << 9
    TARGET_REACHED = 1 << 10
    INTERNAL_LIMIT_ACTIVE = 1 << 11
    FOLLOWS_COMMAND = 1 << 12  #: cyclic synchronous modes: the drive follows the command value


class State(IntEnum):
    """States of the CiA 402 power drive system state machine."""

    UNKNOWN = 0  #: the statusword matches none of the patterns below
    NOT_READY_TO_SWITCH_ON = 1
    SWITCH_ON_DISABLED = 2
    READY_TO_SWITCH_ON = 3
    SWITCHED_ON = 4
    OPERATION_ENABLED = 5
    QUICK_STOP_ACTIVE = 6
    FAULT_REACTION_ACTIVE = 7
    FAULT = 8

    @property
    def label(self) -> str:
        """The state's name as the standard writes it, e.g. ``operation enabled``."""
        return self.name.lower().replace("_", " ")


#: (mask, value, state) of CiA 402 table "statusword bits for the state".
_STATE_PATTERNS: Final = (
    (0x4F, 0x00, State.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, State.SWITCH_ON_DISABLED),
    (0x6F, 0x21, State.READY_TO_SWITCH_ON),
    (0x6F, 0x23, State.SWITCHED_ON),
    (0x6F, 0x27, State.OPERATION_ENABLED),
    (0x6F, 0x07, State.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, State.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, State.FAULT),
)


def _state_table() -> tuple[State, ...]:
    table = []
    for low in range(0x80):
        state = State.UNKNOWN
        for mask, value, candidate in _STATE_PATTERNS:
            if low & mask == value:
                state = candidate
                break
        table.append(state)
    return tuple(table)


#: State for each value of the statusword's low 7 bits; the only bits that matter.
_STATE_BY_LOW_BITS: Final = _state_table()


def decode_state(statusword: int) -> State:
    """The CiA 402 state a statusword reports. RT-safe (one table lookup).

    :param statusword: 0x6041 value (only bits 0–6 are used).
    :returns: the state, :attr:`State.UNKNOWN` for a pattern the standard does not define.
    """
    return _STATE_BY_LOW_BITS[statusword & 0x7F]


class Mode(IntEnum):
    """Modes of operation (0x6060 / 0x6061) used by this driver."""

    CYCLIC_SYNC_POSITION = 8
    CYCLIC_SYNC_VELOCITY = 9
    CYCLIC_SYNC_TORQUE = 10

    @property
    def supported_bit(self) -> int:
        """The bit of 0x6502 (supported drive modes) that announces this mode."""
        return 1 << (self.value - 1)


def is_disabling(controlword: int) -> bool:
    """Whether a controlword commands the power stage off or a stop (CiA 402 command coding):
    disable voltage (xxxx xx0x), quick stop (xxxx x01x) or shutdown (xxxx x110). 'Switch on' /
    'disable operation' (0x0007) and 'enable operation' (0x000F) are not, with or without the
    fault reset bit 7: it acts only in 'fault', so 0x008F enables operation in any other state."""
    return decode_command(controlword) in _DISABLING


# --- The device side of the same facts (the simulated drive, virtual_bus) ----------
PREDEFINED_ERROR_FIELD: Final = ODVar(0x1003, 0, "<B", "pre-defined error field")
COB_ID_SYNC: Final = ODVar(0x1005, 0, "<I", "COB-ID SYNC")
COMMUNICATION_CYCLE_PERIOD: Final = ODVar(0x1006, 0, "<I", "communication cycle period")
COB_ID_EMCY: Final = ODVar(0x1014, 0, "<I", "COB-ID EMCY")
IDENTITY: Final = ODVar(0x1018, 0, "<B", "identity object")
ERROR_CODE: Final = ODVar(0x603F, 0, "<H", "error code")
QUICK_STOP_OPTION: Final = ODVar(0x605A, 0, "<h", "quick stop option code")
TORQUE_DEMAND: Final = ODVar(0x6074, 0, "<h", "torque demand")
DC_LINK_VOLTAGE: Final = ODVar(0x6079, 0, "<I", "DC link circuit voltage")
POSITION_ENCODER_RESOLUTION: Final = ODVar(0x608F, 0, "<B", "position encoder resolution")
GEAR_RATIO: Final = ODVar(0x6091, 0, "<B", "gear ratio")

PDO_COUNT: Final = 4  #: RPDOs and TPDOs each with a COB-ID in the predefined connection set
COB_ID_EXTENDED: Final = 1 << 29  #: COB-ID bit 29 (SYNC, EMCY, PDO): a 29-bit identifier
SYNC_COB_ID_GENERATE: Final = 1 << 30  #: 0x1005 bit 30: this device produces the SYNC
EMCY_COB_ID_INVALID: Final = 1 << 31  #: 0x1014 bit 31: EMCY does not exist / is not valid
COB_ID_11BIT_MASK: Final = 0x7FF
TRANSMISSION_TYPE_SYNC_MAX: Final = 240  #: 0 acyclic, 1–240 every n-th SYNC; 254/255 events
TRANSMISSION_TYPE_EVENT_MIN: Final = 254  #: 254 manufacturer, 255 device profile event driven
NO_MODE: Final = 0  #: 0x6060 value "no mode" (the power-on value of most drives)


class ControlBit(IntFlag):
    """Controlword (0x6040) bits of CiA 402."""

    SWITCH_ON = 1 << 0
    ENABLE_VOLTAGE = 1 << 1
    QUICK_STOP = 1 << 2  #: active low: 0 commands a quick stop
    ENABLE_OPERATION = 1 << 3
    FAULT_RESET = 1 << 7
    HALT = 1 << 8


def decode_command(controlword: int) -> Command:
    """The device control command a controlword carries (CiA 402 "command coding", bits 0–3).

    Bit 7 (fault reset) is not looked at. 0x0007 decodes as :attr:`Command.SWITCH_ON`, which in
    *operation enabled* is 'disable operation'; 0x000F as 'enable operation', which in
    *ready to switch on* is 'switch on' + 'enable operation'.
    """
    low = controlword & 0x0F
    if not low & ControlBit.ENABLE_VOLTAGE:
        return Command.DISABLE_VOLTAGE  # xxxx xx0x
    if not low & ControlBit.QUICK_STOP:
        return Command.QUICK_STOP  # xxxx x01x
    if not low & ControlBit.SWITCH_ON:
        return Command.SHUTDOWN  # xxxx x110
    if low & ControlBit.ENABLE_OPERATION:
        return Command.ENABLE_OPERATION  # xxxx 1111
    return Command.SWITCH_ON  # xxxx 0111


_DISABLING: Final = frozenset({Command.DISABLE_VOLTAGE, Command.QUICK_STOP, Command.SHUTDOWN})


def state_bits(state: State) -> int:
    """Statusword bits 0–3, 5, 6 of a drive in ``state`` (CiA 402 table "statusword bits for
    the state"); 0 for :attr:`State.UNKNOWN`."""
    for _, value, candidate in _STATE_PATTERNS:
        if candidate is state:
            return value
    return 0

#: CiA 301 data type codes of the byte-aligned integer types and their ``struct`` formats.
INTEGER_FORMATS: Final = {
    0x02: "<b",  # INTEGER8
    0x03: "<h",  # INTEGER16
    0x04: "<i",  # INTEGER32
    0x15: "<q",  # INTEGER64
    0x05: "<B",  # UNSIGNED8
    0x06: "<H",  # UNSIGNED16
    0x07: "<I",  # UNSIGNED32
    0x1B: "<Q",  # UNSIGNED64
}
BOOLEAN_TYPE: Final = 0x01  #: CiA 301 BOOLEAN: one byte (0 or 1) in a PDO


def mapping_entry_fields(entry: int) -> tuple[int, int, int]:
    """``(index, subindex, bits)`` of a 32-bit PDO mapping entry (:attr:`ODVar.mapping_entry`)."""
    return entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF


def consumer_heartbeat_entry(node: int, time_ms: int) -> int:
    """A 0x1016 entry (CiA 301): watch node ``node``'s heartbeat with ``time_ms`` (0 = off).

    :param node: node id, 1–127 (the caller's to check).
    :param time_ms: consumer heartbeat time, 0–65535 ms (the caller's to check).
    """
    return node << 16 | time_ms


def consumer_heartbeat_fields(entry: int) -> tuple[int, int]:
    """``(node, time_ms)`` of a 0x1016 entry: bits 16–22 the node id, bits 0–15 the time."""
    return entry >> 16 & 0x7F, entry & 0xFFFF
