"""The CiA 402 automaton of a simulated drive, and the statusword it shows.

The "power drive system" automaton of CiA 402 / IEC 61800-7-201, pure (no I/O, no clock): the
drive's application (:mod:`virtual_bus.drive_application`) feeds it controlwords and fault
events and reads the statusword back. The states, commands and bits are the host's
(:mod:`cia402.objects`): each defined once.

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
- Quick stop (``0x605A``): options 0–4 end in *switch on disabled* once the motor is torque free
  (at once, this is a torque drive), options 5–8 stay in *quick stop active* until *enable
  operation* (transition 16) or *disable voltage* (transition 12).
"""

from __future__ import annotations

from typing import Final

from cia402.objects import (
    NO_MODE,
    Command,
    ControlBit,
    Mode,
    State,
    StatusBit,
    decode_command,
    state_bits,
)

#: Modes 0x6060 accepts: none, and the one mode this drive implements.
ACCEPTED_MODES: Final = frozenset({NO_MODE, int(Mode.CYCLIC_SYNC_TORQUE)})
#: Statusword bits 0–3, 5, 6 per state (CiA 402 state coding), for the compiled lookup.
_STATE_BITS: Final = {state: state_bits(state) for state in State}
_FAULT_RESET = int(ControlBit.FAULT_RESET)
# Plain ints: IntFlag arithmetic would go through Flag.__or__ on every statusword.
_REMOTE = int(StatusBit.REMOTE)
_VOLTAGE_ENABLED = int(StatusBit.VOLTAGE_ENABLED)
_WARNING = int(StatusBit.WARNING)
_TARGET_REACHED = int(StatusBit.TARGET_REACHED)
_FOLLOWS_COMMAND = int(StatusBit.FOLLOWS_COMMAND)
_INTERNAL_LIMIT_ACTIVE = int(StatusBit.INTERNAL_LIMIT_ACTIVE)


class Cia402StateMachine:
    """The CiA 402 automaton of one drive (RT-safe: no allocation, no I/O).

    :param quick_stop_option: 0x605A quick stop option code (0–4: end in *switch on
        disabled*, 5–8: stay in *quick stop active*).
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
        reset_bit = bool(controlword & _FAULT_RESET)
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
        if command is Command.DISABLE_OPERATION:
            return State.SWITCHED_ON  # 5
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
    word = _STATE_BITS[state] | _REMOTE
    if voltage:
        word |= _VOLTAGE_ENABLED
    if warning:
        word |= _WARNING
    if state is State.OPERATION_ENABLED:
        # In CST, "target reached" has no meaning beyond "torque follows"; set as drives do.
        word |= _TARGET_REACHED
        if cst_mode:
            word |= _FOLLOWS_COMMAND
        if limit_active:
            word |= _INTERNAL_LIMIT_ACTIVE
    elif state is State.QUICK_STOP_ACTIVE:
        word |= _TARGET_REACHED  # the motor is torque free: the quick stop has "arrived"
    return word
