"""CiA 402 device side, simulated: object indices, controlword/statusword bits, state machine.

``virtual_bus`` stands in for hardware and must not import ``drivers``, so the simulated drive
names the CiA 402 constants it needs here, once (STYLE.md habit 9). The state machine is the
"power drive system" automaton of CiA 402 / IEC 61800-7-201, pure (no I/O, no clock): the
:class:`~virtual_bus.drive.SimDrive` feeds it controlwords and fault events and reads the
statusword back.

Modelling decisions (a real drive makes the same choices, each documented here):

- *Not ready to switch on* and *fault reaction active* are transient: the drive leaves them
  within one internal cycle, so the automaton passes through them at once (power-up ends in
  *switch on disabled*, a fault ends in *fault*).
- *Switch on* (transition 3, and the combined 3+4 of ``0x0F`` from *ready to switch on*) needs
  the power stage's DC link; without it the drive stays in *ready to switch on*.
- *Enable operation* (transitions 4 and 16) needs mode 10 (cyclic synchronous torque): the only
  mode this drive implements. In any other mode the drive stays in *switched on*.
- A fault reset acts on the rising edge of controlword bit 7 only, and only when no fault cause
  is still present (an overheated power stage stays in *fault* until it has cooled down).
- Quick stop (``0x605A``): options 0–3 end in *switch on disabled* once the motor is torque free
  (at once, this is a torque drive), options 5–7 stay in *quick stop active* until *enable
  operation* (transition 16) or *disable voltage* (transition 12).
"""

from __future__ import annotations

from enum import IntEnum


class Obj(IntEnum):
    """Object dictionary indices used by the simulated drive (CiA 301 / CiA 402)."""

    DEVICE_TYPE = 0x1000
    ERROR_REGISTER = 0x1001
    PREDEFINED_ERROR_FIELD = 0x1003
    COB_ID_SYNC = 0x1005
    COMMUNICATION_CYCLE = 0x1006
    COB_ID_EMCY = 0x1014
    CONSUMER_HEARTBEAT = 0x1016
    PRODUCER_HEARTBEAT = 0x1017
    IDENTITY = 0x1018
    RPDO_COMM_FIRST = 0x1400
    RPDO_MAP_FIRST = 0x1600
    TPDO_COMM_FIRST = 0x1800
    TPDO_MAP_FIRST = 0x1A00
    ABORT_CONNECTION_OPTION = 0x6007
    ERROR_CODE = 0x603F
    CONTROLWORD = 0x6040
    STATUSWORD = 0x6041
    QUICK_STOP_OPTION = 0x605A
    MODES_OF_OPERATION = 0x6060
    MODES_OF_OPERATION_DISPLAY = 0x6061
    POSITION_ACTUAL = 0x6064
    VELOCITY_ACTUAL = 0x606C
    TARGET_TORQUE = 0x6071
    MAX_TORQUE = 0x6072
    TORQUE_DEMAND = 0x6074
    MOTOR_RATED_TORQUE = 0x6076
    TORQUE_ACTUAL = 0x6077
    DC_LINK_VOLTAGE = 0x6079
    POSITION_ENCODER_RESOLUTION = 0x608F
    GEAR_RATIO = 0x6091
    INTERPOLATION_PERIOD = 0x60C2
    SUPPORTED_DRIVE_MODES = 0x6502


#: Number of RPDOs and TPDOs the drive implements (CiA 301 pre-defined connection set).
PDO_COUNT = 4
#: COB-ID bit 31: the PDO does not exist (is disabled).
PDO_COB_INVALID = 1 << 31
#: COB-ID bit 30: no RTR allowed on this PDO.
PDO_COB_NO_RTR = 1 << 30


class Mode(IntEnum):
    """Modes of operation (0x6060 / 0x6061)."""

    NO_MODE = 0
    CYCLIC_SYNC_TORQUE = 10


#: 0x6502 bit per mode (CiA 402: bit 9 is cyclic synchronous torque).
SUPPORTED_MODES_BITS = 1 << 9
#: Modes 0x6060 accepts.
ACCEPTED_MODES = frozenset({Mode.NO_MODE, Mode.CYCLIC_SYNC_TORQUE})


class State(IntEnum):
    """States of the CiA 402 power drive system automaton."""

    NOT_READY_TO_SWITCH_ON = 0
    SWITCH_ON_DISABLED = 1
    READY_TO_SWITCH_ON = 2
    SWITCHED_ON = 3
    OPERATION_ENABLED = 4
    QUICK_STOP_ACTIVE = 5
    FAULT_REACTION_ACTIVE = 6
    FAULT = 7


class Cw(IntEnum):
    """Controlword (0x6040) bits."""

    SWITCH_ON = 1 << 0
    ENABLE_VOLTAGE = 1 << 1
    QUICK_STOP = 1 << 2  # active low: 0 commands a quick stop
    ENABLE_OPERATION = 1 << 3
    FAULT_RESET = 1 << 7
    HALT = 1 << 8


class Sw(IntEnum):
    """Statusword (0x6041) bits."""

    READY_TO_SWITCH_ON = 1 << 0
    SWITCHED_ON = 1 << 1
    OPERATION_ENABLED = 1 << 2
    FAULT = 1 << 3
    VOLTAGE_ENABLED = 1 << 4
    QUICK_STOP = 1 << 5  # active low: 0 while a quick stop is active
    SWITCH_ON_DISABLED = 1 << 6
    WARNING = 1 << 7
    REMOTE = 1 << 9
    TARGET_REACHED = 1 << 10
    INTERNAL_LIMIT_ACTIVE = 1 << 11
    FOLLOWS_COMMAND = 1 << 12  # cyclic synchronous modes: the drive follows the target


#: Statusword state bits (0, 1, 2, 3, 5, 6) per state, CiA 402 table "statusword state coding".
STATE_BITS: dict[State, int] = {
    State.NOT_READY_TO_SWITCH_ON: 0x0000,
    State.SWITCH_ON_DISABLED: 0x0040,
    State.READY_TO_SWITCH_ON: 0x0021,
    State.SWITCHED_ON: 0x0023,
    State.OPERATION_ENABLED: 0x0027,
    State.QUICK_STOP_ACTIVE: 0x0007,
    State.FAULT_REACTION_ACTIVE: 0x000F,
    State.FAULT: 0x0008,
}


class Command(IntEnum):
    """Device control commands decoded from controlword bits 0–3 and 7."""

    NONE = 0
    SHUTDOWN = 1
    SWITCH_ON = 2
    SWITCH_ON_ENABLE = 3  # switch on + enable operation (0x0F)
    DISABLE_VOLTAGE = 4
    QUICK_STOP = 5
    DISABLE_OPERATION = 6
    ENABLE_OPERATION = 7


class EmcyCode(IntEnum):
    """EMCY / 0x603F error codes the simulated drive raises (CiA 301, CiA 402)."""

    NO_ERROR = 0x0000
    UNDERVOLTAGE = 0x3220  # DC link undervoltage
    DRIVE_OVERTEMPERATURE = 0x4310  # excess temperature, device
    MOTOR_BLOCKED = 0x7121  # the mechanism does not move as commanded (the plant failed)
    COMMUNICATION = 0x8100  # NMT left operational while enabled (0x6007 option 1)
    SYNC_LOSS = 0x8130  # life guard / heartbeat error: no SYNC within the timeout
    RPDO_TIMEOUT = 0x8250  # no valid command RPDO within the timeout


class ErrorRegister(IntEnum):
    """0x1001 bits (CiA 301)."""

    GENERIC = 1 << 0
    CURRENT = 1 << 1
    VOLTAGE = 1 << 2
    TEMPERATURE = 1 << 3
    COMMUNICATION = 1 << 4


#: Error register bits set by each fault code (generic is always set while a fault is present).
ERROR_REGISTER_BITS: dict[EmcyCode, int] = {
    EmcyCode.UNDERVOLTAGE: ErrorRegister.GENERIC | ErrorRegister.VOLTAGE,
    EmcyCode.DRIVE_OVERTEMPERATURE: ErrorRegister.GENERIC | ErrorRegister.TEMPERATURE,
    EmcyCode.MOTOR_BLOCKED: ErrorRegister.GENERIC,
    EmcyCode.COMMUNICATION: ErrorRegister.GENERIC | ErrorRegister.COMMUNICATION,
    EmcyCode.SYNC_LOSS: ErrorRegister.GENERIC | ErrorRegister.COMMUNICATION,
    EmcyCode.RPDO_TIMEOUT: ErrorRegister.GENERIC | ErrorRegister.COMMUNICATION,
}


def decode_command(controlword: int) -> Command:
    """Decode the device control command of a controlword (CiA 402 "command coding").

    :param controlword: 0x6040 value.
    :return: the command; :attr:`Command.NONE` for bit patterns without a command.
    """
    low = controlword & 0x0F
    if not low & Cw.ENABLE_VOLTAGE:
        return Command.DISABLE_VOLTAGE  # xxxx xx0x
    if not low & Cw.QUICK_STOP:
        return Command.QUICK_STOP  # xxxx x01x
    if low & 0x07 == 0x06:
        return Command.SHUTDOWN  # xxxx x110
    if low == 0x07:
        return Command.SWITCH_ON  # also "disable operation" from operation enabled
    if low == 0x0F:
        return Command.ENABLE_OPERATION  # also "switch on + enable operation"
    return Command.NONE


class Cia402StateMachine:
    """The CiA 402 automaton of one drive (RT-safe: no allocation, no I/O).

    :param quick_stop_option: 0x605A quick stop option code (0–3: end in *switch on
        disabled*, 5–7: stay in *quick stop active*).
    """

    __slots__ = ("_last_fault_reset", "quick_stop_option", "state")

    def __init__(self, quick_stop_option: int = 2) -> None:
        self.quick_stop_option = quick_stop_option
        self.state = State.SWITCH_ON_DISABLED  # transitions 0 and 1 happen at power-up
        self._last_fault_reset = False

    def reset(self) -> None:
        """Power-up: back to *switch on disabled* (NMT reset node)."""
        self.state = State.SWITCH_ON_DISABLED
        self._last_fault_reset = False

    def fault(self) -> bool:
        """A fault was detected: pass through *fault reaction active* into *fault*.

        :return: ``True`` when this entered the fault state (``False`` if already in it).
        """
        if self.state is State.FAULT:
            return False
        self.state = State.FAULT  # transitions 13 and 14; the reaction (torque off) is at once
        return True

    def apply(
        self, controlword: int, *, voltage: bool, cst_mode: bool, fault_present: bool
    ) -> bool:
        """Apply a controlword (transitions 2–12, 15, 16).

        :param controlword: 0x6040 value.
        :param voltage: the power stage's DC link is up (needed to switch on).
        :param cst_mode: mode 10 is selected (needed to enable operation).
        :param fault_present: a fault cause is still active (blocks the fault reset).
        :return: ``True`` when a fault was reset by this controlword (rising edge of bit 7).
        """
        reset_bit = bool(controlword & Cw.FAULT_RESET)
        rising = reset_bit and not self._last_fault_reset
        self._last_fault_reset = reset_bit
        state = self.state
        if state is State.FAULT:
            if rising and not fault_present:
                self.state = State.SWITCH_ON_DISABLED  # transition 15
                return True
            return False
        if reset_bit:
            return False  # bit 7 set: no other command is evaluated (CiA 402 command coding)
        command = decode_command(controlword)
        self.state = _next_state(state, command, voltage, cst_mode, self.quick_stop_option)
        return False

    def after_quick_stop(self) -> None:
        """End the quick stop as 0x605A says, once the motor is torque free (transition 12)."""
        if self.state is State.QUICK_STOP_ACTIVE and self.quick_stop_option <= 4:
            self.state = State.SWITCH_ON_DISABLED


def _next_state(
    state: State, command: Command, voltage: bool, cst_mode: bool, quick_stop_option: int
) -> State:
    """The transition table of CiA 402 for the non-fault states."""
    if state is State.SWITCH_ON_DISABLED:
        if command is Command.SHUTDOWN:
            return State.READY_TO_SWITCH_ON  # 2
        return state
    if state is State.READY_TO_SWITCH_ON:
        if command is Command.SWITCH_ON:
            return State.SWITCHED_ON if voltage else state  # 3
        if command is Command.ENABLE_OPERATION:  # 3 + 4
            if not voltage:
                return state
            return State.OPERATION_ENABLED if cst_mode else State.SWITCHED_ON
        if command in (Command.DISABLE_VOLTAGE, Command.QUICK_STOP):
            return State.SWITCH_ON_DISABLED  # 7
        return state
    if state is State.SWITCHED_ON:
        if command is Command.ENABLE_OPERATION:
            return State.OPERATION_ENABLED if cst_mode else state  # 4
        if command is Command.SHUTDOWN:
            return State.READY_TO_SWITCH_ON  # 6
        if command in (Command.DISABLE_VOLTAGE, Command.QUICK_STOP):
            return State.SWITCH_ON_DISABLED  # 10
        return state
    if state is State.OPERATION_ENABLED:
        if command is Command.SWITCH_ON:
            return State.SWITCHED_ON  # 5 (disable operation)
        if command is Command.SHUTDOWN:
            return State.READY_TO_SWITCH_ON  # 8
        if command is Command.DISABLE_VOLTAGE:
            return State.SWITCH_ON_DISABLED  # 9
        if command is Command.QUICK_STOP:
            return State.QUICK_STOP_ACTIVE  # 11
        return state
    if state is State.QUICK_STOP_ACTIVE:
        if command is Command.DISABLE_VOLTAGE:
            return State.SWITCH_ON_DISABLED  # 12
        if command is Command.ENABLE_OPERATION and quick_stop_option >= 5 and cst_mode:
            return State.OPERATION_ENABLED  # 16
        return state
    return state


def statusword(
    state: State,
    *,
    voltage: bool,
    warning: bool,
    cst_mode: bool,
    limit_active: bool,
) -> int:
    """The statusword (0x6041) of a drive in ``state``.

    :param state: automaton state.
    :param voltage: DC link up (bit 4, *voltage enabled*).
    :param warning: a warning is present (bit 7).
    :param cst_mode: mode 10 active (bit 12 "drive follows the command value" when enabled).
    :param limit_active: the target torque was clamped at 0x6072 (bit 11).
    :return: 16-bit statusword; bit 9 (remote) is always set: the drive is CAN controlled.
    """
    word = STATE_BITS[state] | Sw.REMOTE
    if voltage:
        word |= Sw.VOLTAGE_ENABLED
    if warning:
        word |= Sw.WARNING
    if state is State.OPERATION_ENABLED:
        # In CST, "target reached" has no meaning beyond "torque follows"; set as drives do.
        word |= Sw.TARGET_REACHED
        if cst_mode:
            word |= Sw.FOLLOWS_COMMAND
        if limit_active:
            word |= Sw.INTERNAL_LIMIT_ACTIVE
    elif state is State.QUICK_STOP_ACTIVE:
        word |= Sw.TARGET_REACHED  # the motor is torque free: the quick stop has "arrived"
    return word
