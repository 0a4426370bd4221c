"""The CiA 402 application of a simulated drive: its device-control objects around the automaton.

The objects a torque drive acts on and reports (controlword 0x6040, statusword 0x6041, modes
0x6060/0x6061, target and max torque 0x6071/0x6072, torque demand 0x6074, the actual values
0x6064/0x606C/0x6077, error code 0x603F, error register 0x1001), the automaton of
:mod:`virtual_bus.cia402_sim`, and what a fault does to them. Pure of I/O: EMCY frames go through
the :class:`~virtual_bus.drive_emcy.EmcyProducer`, the fault causes come from the
:class:`~virtual_bus.drive_faults.FaultState`, and a change of state is reported to the drive
(``on_state_changed``: watchdogs off, torque output recomputed).
"""

from __future__ import annotations

from collections.abc import Callable

from canopen.sdo import SdoAbortedError
from canopen.sdo.constants import ABORT_APPLICATION_DEVICE_STATE, ABORT_INVALID_VALUE

from cia402 import objects
from cia402.emcy import EmcyCode, ErrorRegister
from cia402.objects import Mode, State
from virtual_bus.cia402_sim import ACCEPTED_MODES, Cia402StateMachine, statusword
from virtual_bus.drive_emcy import EmcyProducer
from virtual_bus.drive_faults import FaultState

#: Error register bits this drive sets with each of its fault codes (generic always).
ERROR_REGISTER_BITS: dict[int, int] = {
    EmcyCode.DC_LINK_UNDER_VOLTAGE: ErrorRegister.GENERIC | ErrorRegister.VOLTAGE,
    EmcyCode.EXCESS_TEMPERATURE_DRIVE: ErrorRegister.GENERIC | ErrorRegister.TEMPERATURE,
    EmcyCode.MOTOR_BLOCKED: ErrorRegister.GENERIC,
    EmcyCode.COMMUNICATION: ErrorRegister.GENERIC | ErrorRegister.COMMUNICATION,
    EmcyCode.HEARTBEAT_ERROR: ErrorRegister.GENERIC | ErrorRegister.COMMUNICATION,
    EmcyCode.RPDO_TIMEOUT: ErrorRegister.GENERIC | ErrorRegister.COMMUNICATION,
}

#: Live objects a TPDO packs straight from the application's attribute (the hot path).
LIVE_ATTRIBUTES: dict[int, str] = {
    objects.ERROR_REGISTER.index: "error_register",
    objects.ERROR_CODE.index: "error_code",
    objects.CONTROLWORD.index: "controlword",
    objects.STATUSWORD.index: "statusword",
    objects.MODES_OF_OPERATION.index: "mode",
    objects.MODES_OF_OPERATION_DISPLAY.index: "mode",
    objects.POSITION_ACTUAL.index: "position",
    objects.VELOCITY_ACTUAL.index: "velocity",
    objects.TARGET_TORQUE.index: "target_torque",
    objects.MAX_TORQUE.index: "max_torque",
    objects.TORQUE_DEMAND.index: "torque_demand",
    objects.TORQUE_ACTUAL.index: "torque_actual",
}
_ENABLED = State.OPERATION_ENABLED
_CST = int(Mode.CYCLIC_SYNC_TORQUE)


class DriveApplication:
    """Device-control objects and automaton of one CiA 402 torque drive. RT-safe.

    :param faults: the drive's fault causes (power stage, temperature, mechanism).
    :param emcy: sends the EMCY frames and keeps the error history.
    :param on_state_changed: called after every change of the automaton's state.
    """

    def __init__(
        self, faults: FaultState, emcy: EmcyProducer, on_state_changed: Callable[[], None]
    ) -> None:
        self._faults = faults
        self._emcy = emcy
        self._on_state_changed = on_state_changed
        self.machine = Cia402StateMachine()
        # Inputs of the last controlword that changed nothing (see apply_controlword).
        self._idle_inputs: tuple[object, ...] | None = None
        self.abort_option = 1  #: 0x6007
        self.controlword = 0
        self.mode = 0
        self.target_torque = 0  #: ‰
        self.max_torque = 0  #: ‰
        self.torque_demand = 0  #: ‰, the target clamped at 0x6072, 0 unless enabled
        self.limit_active = False
        self.rated_torque_mnm = 1
        self.error_code = 0
        self.error_register = 0
        self.position = 0  #: increments, sampled at SYNC
        self.velocity = 0  #: increments/s
        self.torque_actual = 0  #: ‰
        #: 0x6041, kept current by refresh_statusword wherever one of its inputs changes.
        self.statusword = 0

    def power_on(self, quick_stop_option: int, abort_option: int, mode: int) -> None:
        """Power-on values (NMT reset node, and construction); the rated and max torque are
        the drive's to set (they scale the plant coupling too)."""
        self.machine = Cia402StateMachine(quick_stop_option)
        self._idle_inputs = None
        self.abort_option = abort_option
        self.controlword = 0
        self.mode = mode
        self.target_torque = 0
        self.torque_demand = 0
        self.limit_active = False
        self.error_code = 0
        self.error_register = 0
        self.position = 0
        self.velocity = 0
        self.torque_actual = 0

    @property
    def state(self) -> State:
        """CiA 402 state."""
        return self.machine.state

    def refresh_statusword(self) -> None:
        """Recompute 0x6041 from its inputs: the state, the power stage, the mode, the limit.

        Called where they change: a state change (:meth:`_state_changed`, which every change
        of the automaton's state passes), the power stage, the mode (:meth:`write_mode`), the
        limit (:meth:`demand`) and the resets.
        """
        faults = self._faults
        self.statusword = statusword(
            self.machine.state,
            voltage=faults.voltage,
            warning=faults.warning,
            cst_mode=self.mode == _CST,
            limit_active=self.limit_active,
        )

    def apply_controlword(self, controlword: int) -> None:
        """0x6040 written (RPDO or SDO): the automaton's transitions 2–12, 15, 16."""
        self.controlword = controlword
        machine = self.machine
        before = machine.state
        faults = self._faults
        fault_present = faults.cause_present()
        inputs = (
            machine,
            controlword,
            faults.voltage,
            self.mode,
            fault_present,
            machine.quick_stop_option,
            before,
        )
        if inputs == self._idle_inputs:
            # The last call had these inputs and changed nothing: the automaton is at a fixed
            # point for them (its bit 7 memory is this controlword's), so nothing would change.
            return
        was_reset = machine.apply(
            controlword,
            voltage=faults.voltage,
            cst_mode=self.mode == _CST,
            fault_present=fault_present,
        )
        if was_reset:
            self.error_code = EmcyCode.NO_ERROR
            self.error_register = 0
            self._emcy.send(EmcyCode.NO_ERROR, 0)
        machine.after_quick_stop()  # a torque drive is torque free at once
        if machine.state is not before:
            self._idle_inputs = None
            self._state_changed()
        else:
            self._idle_inputs = None if was_reset else inputs

    def fault(self, code: int) -> None:
        """Enter *fault* with ``code``: torque off, 0x603F/0x1001/0x1003 set, EMCY sent."""
        self.machine.fault()
        self.error_code = int(code)
        self.error_register |= ERROR_REGISTER_BITS[code]
        emcy = self._emcy
        emcy.record(code)
        emcy.send(code, self.error_register)
        self._state_changed()

    def demand(self) -> int:
        """The torque the drive applies now, ‰: the target clamped at ±0x6072 in *operation
        enabled*, mode 10, with the power stage up; 0 otherwise. Sets 0x6074 and bit 11."""
        permille = 0
        limited = False
        if self.machine.state is _ENABLED and self.mode == _CST and self._faults.voltage:
            limit = self.max_torque
            target = self.target_torque
            permille = -limit if target < -limit else limit if target > limit else target
            limited = permille != target
        if limited != self.limit_active:
            self.limit_active = limited
            self.refresh_statusword()
        self.torque_demand = permille
        return permille

    def write_mode(self, mode: int) -> None:
        """0x6060 written: modes 0 and 10 only, and no change while enabled.

        :raises SdoAbortedError: 0x06090030 (invalid value), 0x08000022 (device state).
        """
        if mode not in ACCEPTED_MODES:
            raise SdoAbortedError(ABORT_INVALID_VALUE)
        if mode != self.mode and self.machine.state is State.OPERATION_ENABLED:
            raise SdoAbortedError(ABORT_APPLICATION_DEVICE_STATE)
        self.mode = mode
        self.refresh_statusword()

    def set_target(self, permille: int) -> None:
        """0x6071 written."""
        self.target_torque = permille

    def set_max_torque(self, permille: int) -> None:
        """0x6072 written."""
        self.max_torque = permille

    def set_quick_stop_option(self, option: int) -> None:
        """0x605A written: 0 disable drive function, 1–4 stop then 'switch on disabled', 5–8
        stop and stay in 'quick stop active' (the EDS limits the range)."""
        self.machine.quick_stop_option = option

    def set_abort_option(self, option: int) -> None:
        """0x6007 written: the reaction to a lost host (0 none, 1 fault, 2 disable voltage,
        3 quick stop)."""
        self.abort_option = option

    def _state_changed(self) -> None:
        self.refresh_statusword()
        self._on_state_changed()
