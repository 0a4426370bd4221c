"""One simulated CANopen CiA 402 servo drive (cyclic synchronous torque) on a virtual bus port.

The drive is built the way the ``canopen`` library is cut (STYLE.md, "canopen"): the object
dictionary comes from the shipped EDS through :class:`canopen.LocalNode`, whose SDO server
answers every SDO request (nothing hand-written); a :class:`canopen.Network` without a bus
(:mod:`virtual_bus.drive_network`) is the transport seam (``notify`` in, ``send_message`` out
to the :class:`DevicePort`). The parts ``LocalNode`` lacks are here: NMT with boot-up and
resets, the heartbeat producer and the watchdogs on the port's timers (so they run on
simulated time in lockstep), EMCY, TPDOs packed on SYNC from the *current* mapping in the
object dictionary, synchronous RPDOs applied at the next SYNC, and the CiA 402 automaton
(:mod:`virtual_bus.cia402_sim`).

Units inside the drive are CAN units: position in encoder increments (motor side), velocity in
increments/s, torque in ‰ of the motor rated torque 0x6076 (mN·m). The plant works in SI at the
output axis, joint frame. Per SYNC, with ``k = gear · counts_per_rev / 2π``:

- position actual 0x6064 = ``round(sign · (q − offset) · k)`` wrapped to int32, the exact
  inverse of the host's ``q = sign · inc / k + offset``;
- velocity actual 0x606C = ``round(sign · q̇ · k)``;
- torque actual 0x6077 = ``round(1000 · sign · τ_applied / (rated · gear · η))``;
- output torque = ``sign · ‰/1000 · rated · gear · η`` with ‰ the target torque 0x6071 clamped
  at ±0x6072, only in *operation enabled* with mode 10 and the power stage up.

Safety as a drive does it: once *operation enabled* has seen a SYNC (an RPDO), a gap of
``sync_timeout`` (``command_timeout``) faults the drive (EMCY 0x8130 / 0x8250, torque off).
NMT *stopped* and resets while enabled act as 0x6007 says (1 = fault 0x8100, 2 = disable
voltage, 3 = quick stop). The heartbeat consumer 0x1016 (one entry: the host) watches the
host's heartbeat once it has seen one; a gap of the consumer time sends EMCY 0x8130 and,
while enabled, applies 0x6007 (1 = fault 0x8130, 2 = disable voltage, 3 = quick stop).
RPDOs are only taken in NMT *operational*, SDO in *pre-operational* and *operational*.
"""

from __future__ import annotations

import functools
import logging
import math
import operator
import struct
from collections.abc import Callable, Sequence
from fractions import Fraction
from typing import Any, Final, Protocol

import can
import canopen
from canopen.objectdictionary import ODVariable
from canopen.sdo import SdoAbortedError
from canopen.sdo.constants import (
    ABORT_APPLICATION_DEVICE_STATE,
    ABORT_INVALID_VALUE,
    ABORT_VALUE_TOO_HIGH,
    ABORT_VALUE_TOO_LOW,
)

from virtual_bus.cia402_sim import (
    ACCEPTED_MODES,
    ERROR_REGISTER_BITS,
    Cia402StateMachine,
    EmcyCode,
    ErrorRegister,
    Mode,
    Obj,
    State,
    statusword,
)
from virtual_bus.drive_faults import DriveFault, FaultTimeline, PowerCutMode, fault_applies
from virtual_bus.drive_network import PortNetwork
from virtual_bus.drive_pdo import (
    PdoLayout,
    RpdoLayout,
    check_pdo_write,
    compile_layout,
    is_pdo_parameter,
)
from virtual_bus.drive_timers import HeartbeatConsumer, HeartbeatProducer, LinkWatchdog
from virtual_bus.errors import VirtualBusOperationError
from virtual_bus.spec import DriveSpec

LOG = logging.getLogger(__name__)
#: Objects a TPDO packs straight from the drive's attribute (the hot path).
_LIVE_ATTRIBUTES: dict[int, str] = {
    Obj.ERROR_REGISTER: "_error_register",
    Obj.ERROR_CODE: "_error_code",
    Obj.CONTROLWORD: "_controlword",
    Obj.STATUSWORD: "_statusword",
    Obj.MODES_OF_OPERATION: "_mode",
    Obj.MODES_OF_OPERATION_DISPLAY: "_mode",
    Obj.POSITION_ACTUAL: "_position",
    Obj.VELOCITY_ACTUAL: "_velocity",
    Obj.TARGET_TORQUE: "_target_torque",
    Obj.MAX_TORQUE: "_max_torque",
    Obj.TORQUE_DEMAND: "_torque_demand",
    Obj.TORQUE_ACTUAL: "_torque_actual",
}
_ENABLED = State.OPERATION_ENABLED
_CST = int(Mode.CYCLIC_SYNC_TORQUE)
_NS_PER_S = 1_000_000_000
_EMCY = struct.Struct("<HB5s")
_COB_INVALID = 1 << 31
_VENDOR_ZERO = bytes(5)
_HISTORY = 4  # sub-indices of 0x1003
_INT32 = 1 << 32


class Nmt:
    """NMT states as the heartbeat carries them (CiA 301)."""

    INITIALISING: Final = 0x00
    STOPPED: Final = 0x04
    OPERATIONAL: Final = 0x05
    PRE_OPERATIONAL: Final = 0x7F


_NMT_START, _NMT_STOP, _NMT_PRE_OP, _NMT_RESET_NODE, _NMT_RESET_COMM = 1, 2, 128, 129, 130


class DevicePort(Protocol):
    """What a device needs from its attachment to a bus (see :mod:`virtual_bus.port`)."""

    def send(self, msg: can.Message) -> None:
        """Transmit ``msg`` at the port's current time."""

    def now_ns(self) -> int:
        """The port's clock, ns."""

    def schedule(self, t_ns: int, callback: Callable[[], None]) -> Any:
        """Run ``callback()`` at ``t_ns``; returns a handle with ``cancel()``."""


class JointPlant(Protocol):
    """The part of the plant one drive acts on (see :mod:`virtual_bus.plant`)."""

    def advance_to(self, t_ns: int) -> None:
        """Integrate up to ``t_ns``."""

    def joint_position(self, i: int) -> float:
        """Output-axis angle of joint ``i``, rad."""

    def joint_velocity(self, i: int) -> float:
        """Output-axis velocity of joint ``i``, rad/s."""

    def set_joint_torque(self, i: int, tau: float) -> None:
        """Commanded output-axis torque of joint ``i``, N·m."""

    def applied_torque(self, i: int) -> float:
        """Torque the actuator of joint ``i`` applies now (after the rise delay), N·m."""


class SimDrive:
    """A CiA 402 servo drive node: OD from the EDS, SDO server, NMT, heartbeat, EMCY, PDOs.

    Build it, then :meth:`start` it on a port whose frame callback is :meth:`on_frame`.
    Callbacks must be serialized by the port (the medium calls them under its lock).

    :param spec: the drive's parameters (node id, encoder, gear, torque scaling, watchdogs).
    :param plant: the mechanics; the drive acts on joint ``spec.joint``.
    :param faults: injected faults; those for other joints are ignored.
    :raises canopen.ObjectDictionaryError: if the EDS cannot be read (never for the shipped one).
    """

    def __init__(
        self, spec: DriveSpec, plant: JointPlant, faults: Sequence[DriveFault] = ()
    ) -> None:
        self.spec = spec
        self.node_id = spec.node_id
        self._plant = plant
        self._joint = spec.joint
        self._faults = tuple(f for f in faults if fault_applies(f, spec.joint))
        self._port: DevicePort | None = None
        self._plant_time_ns = -1
        self._nm_per_permille = 0.0  # output-axis N·m (joint frame) per ‰ of target torque
        self._sdo_rx = 0x600 + spec.node_id
        self._tx_messages: dict[int, can.Message] = {}
        self._node = canopen.LocalNode(spec.node_id, str(spec.eds))
        self._od = self._node.object_dictionary
        self._network = PortNetwork(self._transmit)
        self._network.add_node(self._node)
        # canopen's NmtSlave runs the heartbeat on the bus's send_periodic thread (wall clock)
        # and sends no boot-up after a reset; this drive owns NMT and the heartbeat itself.
        self._network.unsubscribe(0, self._node.nmt.on_command)
        self._node._write_callbacks.remove(self._node.nmt.on_write)
        self._node.add_read_callback(self._on_sdo_read)
        self._node.add_write_callback(self._on_sdo_write)
        # Application state; power-on values are set by _reset_application().
        self._machine = Cia402StateMachine()
        # Inputs of the last controlword that changed nothing (see _apply_controlword).
        self._idle_inputs: tuple[object, ...] | None = None
        self._abort_option = 1
        self._controlword = 0
        self._mode = 0
        self._target_torque = 0
        self._torque_demand = 0
        self._limit_active = False
        self._rated_torque_mnm = 1
        self._full_scale_mnm = 1.0  # 0x6076 at the output axis, mN·m: 1000 ‰ of torque actual
        self._max_torque = 0
        self._error_code = 0
        self._error_register = 0
        self._history: list[int] = []
        self._position = 0
        self._velocity = 0
        self._torque_actual = 0
        self._silent = False
        self._overheated = False
        self._blocked = False  # the plant failed: no reset clears it
        self._power_cut: PowerCutMode | None = None
        self._voltage = True
        # 0x6041, kept current by _refresh_statusword wherever one of its inputs changes.
        self._statusword = 0
        self._rpdo_pending: tuple[RpdoLayout, bytes] | None = None
        self._watchdog = LinkWatchdog(
            round(spec.sync_timeout * _NS_PER_S),
            round(spec.command_timeout * _NS_PER_S),
            self._fault,
        )
        self._heartbeat = HeartbeatProducer(self._send_heartbeat)
        self._consumer = HeartbeatConsumer(self._host_heartbeat_lost)
        self._consumer_cob = -1
        self._sync_cob = 0x80
        self._layout = PdoLayout(())
        self._layout_dirty = True
        self._readers: dict[int, Callable[[int], int | None]] = {
            Obj.ERROR_REGISTER: lambda sub: self._error_register,
            Obj.PREDEFINED_ERROR_FIELD: self._read_error_history,
            Obj.ERROR_CODE: lambda sub: self._error_code,
            Obj.CONTROLWORD: lambda sub: self._controlword,
            Obj.STATUSWORD: lambda sub: self.statusword,
            Obj.MODES_OF_OPERATION: lambda sub: self._mode,
            Obj.MODES_OF_OPERATION_DISPLAY: lambda sub: self._mode,
            Obj.POSITION_ACTUAL: lambda sub: self._fresh_position(),
            Obj.VELOCITY_ACTUAL: lambda sub: self._velocity,
            Obj.TARGET_TORQUE: lambda sub: self._target_torque,
            Obj.MAX_TORQUE: lambda sub: self._max_torque,
            Obj.TORQUE_DEMAND: lambda sub: self._torque_demand,
            Obj.MOTOR_RATED_TORQUE: lambda sub: self._rated_torque_mnm,
            Obj.TORQUE_ACTUAL: lambda sub: self._torque_actual,
            Obj.DC_LINK_VOLTAGE: lambda sub: self._dc_link_mv if self._voltage else 0,
            Obj.POSITION_ENCODER_RESOLUTION: self._read_encoder_resolution,
            Obj.GEAR_RATIO: self._read_gear_ratio,
            Obj.QUICK_STOP_OPTION: lambda sub: self._machine.quick_stop_option,
            Obj.ABORT_CONNECTION_OPTION: lambda sub: self._abort_option,
        }
        # Writers of objects without sub-indices take the value only: an RPDO calls them as is.
        self._setters: dict[int, Callable[[int], None]] = {
            Obj.CONTROLWORD: self._apply_controlword,
            Obj.MODES_OF_OPERATION: self._write_mode,
            Obj.TARGET_TORQUE: self._set_target,
            Obj.MAX_TORQUE: self._set_max_torque,
            Obj.MOTOR_RATED_TORQUE: self._set_rated,
            Obj.QUICK_STOP_OPTION: self._set_quick_stop_option,
            Obj.ABORT_CONNECTION_OPTION: self._set_abort_option,
            Obj.PRODUCER_HEARTBEAT: self._restart_heartbeat,
            Obj.COB_ID_SYNC: self._set_sync_cob,
        }
        self._writers: dict[int, Callable[[int, int], None]] = {
            Obj.PREDEFINED_ERROR_FIELD: self._write_error_history,
            Obj.CONSUMER_HEARTBEAT: self._set_consumer,
            **{index: _ignoring_subindex(setter) for index, setter in self._setters.items()},
        }
        self._dc_link_mv = self._default(Obj.DC_LINK_VOLTAGE)
        self._k = spec.gear_ratio * spec.counts_per_rev / (2.0 * math.pi)
        self._reset_application()
        self._nmt = Nmt.INITIALISING
        self._timeline = FaultTimeline((), 0)
        self.on_first_sync: Callable[[int], None] | None = None

    # -- life cycle ----------------------------------------------------------------------------

    def start(self, port: DevicePort) -> None:
        """Power up on ``port``: boot-up message, then NMT *pre-operational*.

        :param port: the port whose ``on_frame`` callback is this drive's :meth:`on_frame`.
        """
        self._port = port
        self._boot()

    def start_scenario(self, origin_ns: int) -> None:
        """Place the injected faults on the clock: scenario time 0 is ``origin_ns``.

        :param origin_ns: port time of scenario time 0, ns.
        """
        port = self._require_port()
        self._timeline = FaultTimeline(self._faults, origin_ns)
        for t_ns in self._timeline.boundaries():
            port.schedule(t_ns, self._update_faults)
        self._update_faults()

    @property
    def nmt_state(self) -> int:
        """NMT state as in the heartbeat (:class:`Nmt`)."""
        return self._nmt

    @property
    def state(self) -> State:
        """CiA 402 state."""
        return self._machine.state

    @property
    def statusword(self) -> int:
        """Statusword 0x6041 now."""
        return self._statusword

    def _refresh_statusword(self) -> None:
        """Recompute 0x6041 from its inputs: the state, the power stage, the mode, the limit.

        Called where they change: a state change (:meth:`_state_changed`, which every change
        of the automaton's state passes), the power stage (:meth:`_update_faults`), the mode
        (:meth:`_write_mode`), the limit (:meth:`_update_output`) and the resets.
        """
        self._statusword = statusword(
            self._machine.state,
            voltage=self._voltage,
            warning=self._power_cut is PowerCutMode.VOLTAGE,
            cst_mode=self._mode == Mode.CYCLIC_SYNC_TORQUE,
            limit_active=self._limit_active,
        )

    @property
    def error_code(self) -> int:
        """0x603F: the code of the present fault, 0 without one."""
        return self._error_code

    # -- frames in -----------------------------------------------------------------------------

    def on_frame(self, msg: can.Message) -> None:
        """Port callback: one received frame, at its end time. RT-safe (no blocking)."""
        if self._silent or msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return
        can_id = msg.arbitration_id
        if can_id == 0:
            self._on_nmt(msg.data)
            return
        if can_id == self._consumer_cob:
            self._consumer.beat()
            return
        nmt = self._nmt
        if nmt == Nmt.STOPPED:
            return
        if self._layout_dirty:
            self._recompile()
        if can_id == self._sync_cob:
            self._on_sync()
            return
        if nmt == Nmt.OPERATIONAL:
            rpdo = self._layout.rpdos.get(can_id)
            if rpdo is not None:
                self._on_rpdo(rpdo, msg.data)
                return
        if can_id == self._sdo_rx:
            self._network.notify(can_id, msg.data, msg.timestamp)

    def _on_nmt(self, data: bytearray) -> None:
        if len(data) != 2 or data[1] not in (0, self.node_id):
            return
        command = data[0]
        if command == _NMT_START:
            self._set_nmt(Nmt.OPERATIONAL)
        elif command == _NMT_STOP:
            self._connection_lost()
            self._set_nmt(Nmt.STOPPED)
        elif command == _NMT_PRE_OP:
            self._set_nmt(Nmt.PRE_OPERATIONAL)
        elif command == _NMT_RESET_NODE:
            self._connection_lost()
            self._reset_application()
            self._boot()
            self._update_faults()
        elif command == _NMT_RESET_COMM:
            self._connection_lost()
            self._reset_communication()
            self._boot()

    def _set_nmt(self, state: int) -> None:
        if state != self._nmt:
            self._nmt = state
            self._rpdo_pending = None

    # -- cyclic --------------------------------------------------------------------------------

    def _on_sync(self) -> None:
        port = self._require_port()
        if self.on_first_sync is not None:
            hook, self.on_first_sync = self.on_first_sync, None
            hook(port.now_ns())
        t_ns = port.now_ns()  # after the hook: on the wall clock, time has moved on
        self._watchdog.last_sync_ns = t_ns
        self._sample(t_ns, self._timeline.take_glitch(t_ns))
        applied = False
        if self._nmt == Nmt.OPERATIONAL:
            for tpdo in self._layout.tpdos:
                data = tpdo.pack_on_sync()
                if data is not None:
                    self._transmit(tpdo.cob_id, data)
            pending = self._rpdo_pending
            if pending is not None:
                self._rpdo_pending = None
                self._apply_rpdo(*pending)
                applied = True
        self._update_output()
        # Monitoring starts with the first SYNC (RPDO) that finds or brings the drive enabled.
        self._arm(sync=True, rpdo=applied)

    def _on_rpdo(self, rpdo: RpdoLayout, data: bytearray) -> None:
        if len(data) < rpdo.size:
            return  # CiA 301: a too-short PDO is not processed (it is not a valid command)
        self._watchdog.last_rpdo_ns = self._require_port().now_ns()
        if rpdo.synchronous:
            self._rpdo_pending = (rpdo, bytes(data))
            self._arm(sync=False, rpdo=True)
        else:
            self._apply_rpdo(rpdo, bytes(data))
            self._update_output()
            self._arm(sync=False, rpdo=True)

    def _apply_rpdo(self, rpdo: RpdoLayout, data: bytes) -> None:
        for setter, value in zip(rpdo.setters, rpdo.unpack(data), strict=True):
            try:
                setter(value)
            except SdoAbortedError:
                continue  # a value the drive refuses is ignored, as over SDO it is refused

    def _advance_plant(self, t_ns: int) -> None:
        """Move the plant to ``t_ns``; a mechanism that broke (PlantError) blocks the motor."""
        self._plant_time_ns = t_ns
        try:
            self._plant.advance_to(t_ns)
        except VirtualBusOperationError as exc:
            if not self._blocked:
                LOG.error("drive %d: the mechanism failed: %s", self.node_id, exc)
                self._blocked = True
            if self._machine.state is not State.FAULT:  # also after a reset node
                self._fault(EmcyCode.MOTOR_BLOCKED)

    def _sample(self, t_ns: int, glitch: int) -> None:
        plant = self._plant
        self._advance_plant(t_ns)
        spec = self.spec
        j = self._joint
        sign = spec.sign
        counts = round(sign * (plant.joint_position(j) - spec.offset) * self._k) + glitch
        self._position = _wrap_int32(counts)
        self._velocity = _wrap_int32(round(sign * plant.joint_velocity(j) * self._k))
        permille = round(1_000_000.0 * sign * plant.applied_torque(j) / self._full_scale_mnm)
        self._torque_actual = max(-32768, min(32767, permille))

    def _fresh_position(self) -> int:
        """Position for an SDO read: a fresh sample (drives sample continuously)."""
        self._sample(self._require_port().now_ns(), 0)
        return self._position

    def _update_output(self) -> None:
        """Set the plant's torque from the target, the state, the mode and the power stage."""
        permille = 0
        limited = False
        if self._machine.state is _ENABLED and self._mode == _CST and self._voltage:
            limit = self._max_torque
            target = self._target_torque
            permille = -limit if target < -limit else limit if target > limit else target
            limited = permille != target
        if limited != self._limit_active:
            self._limit_active = limited
            self._refresh_statusword()
        self._torque_demand = permille
        if self._port is not None:
            now = self._port.now_ns()
            if now != self._plant_time_ns:  # torque changes between SYNCs act from now on
                self._advance_plant(now)
        self._plant.set_joint_torque(self._joint, permille * self._nm_per_permille)

    # -- CiA 402 -------------------------------------------------------------------------------

    def _apply_controlword(self, controlword: int) -> None:
        self._controlword = controlword
        machine = self._machine
        before = machine.state
        fault_present = self._fault_cause_present()
        inputs = (
            machine,
            controlword,
            self._voltage,
            self._mode,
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
            voltage=self._voltage,
            cst_mode=self._mode == Mode.CYCLIC_SYNC_TORQUE,
            fault_present=fault_present,
        )
        if was_reset:
            self._error_code = EmcyCode.NO_ERROR
            self._error_register = 0
            self._send_emcy(EmcyCode.NO_ERROR, 0)
        machine.after_quick_stop()  # a torque drive is torque free at once
        if machine.state is not before:
            self._idle_inputs = None
            self._state_changed()
        else:
            self._idle_inputs = None if was_reset else inputs

    def _state_changed(self) -> None:
        self._refresh_statusword()
        self._watchdog.disarm()
        self._update_output()

    def _fault(self, code: EmcyCode) -> None:
        """Enter *fault* with ``code``: torque off, 0x603F/0x1001/0x1003 set, EMCY sent."""
        self._machine.fault()
        self._error_code = int(code)
        self._error_register |= ERROR_REGISTER_BITS[code]
        self._history.insert(0, code)
        del self._history[_HISTORY:]
        self._send_emcy(code, self._error_register)
        self._state_changed()

    def _fault_cause_present(self) -> bool:
        return self._overheated or self._blocked or self._power_cut is PowerCutMode.UNDERVOLTAGE

    def _host_heartbeat_lost(self) -> None:
        """0x1016 consumer timeout: EMCY 0x8130, then the 0x6007 reaction while enabled."""
        if self._machine.state is State.OPERATION_ENABLED and self._abort_option == 1:
            self._fault(EmcyCode.SYNC_LOSS)
            return
        self._send_emcy(EmcyCode.SYNC_LOSS, self._error_register | ErrorRegister.COMMUNICATION)
        self._connection_lost()

    def _set_consumer(self, subindex: int, entry: int) -> None:
        if subindex != 1:
            raise SdoAbortedError(ABORT_INVALID_VALUE)  # sub 0 is read-only (one entry)
        self._consumer.configure(self._port, entry)
        self._consumer_cob = self._consumer.cob_id

    def _connection_lost(self) -> None:
        """0x6007 on NMT stopped / reset while the drive is enabled (CiA 402)."""
        if self._machine.state is not State.OPERATION_ENABLED or self._abort_option == 0:
            return
        if self._abort_option == 1:
            self._fault(EmcyCode.COMMUNICATION)
        elif self._abort_option == 2:
            self._apply_controlword(0x0000)  # disable voltage
        else:
            self._apply_controlword(0x0002)  # quick stop

    def _update_faults(self) -> None:
        """Re-evaluate the injected fault windows at the port's time (timer callback)."""
        now = self._require_port().now_ns()
        timeline = self._timeline
        self._silent = timeline.silent(now)
        self._overheated = timeline.overheated(now)
        self._power_cut = timeline.power_cut(now)
        self._voltage = self._power_cut is None
        self._refresh_statusword()
        state = self._machine.state
        if self._power_cut is PowerCutMode.UNDERVOLTAGE and state in (
            State.SWITCHED_ON,
            State.OPERATION_ENABLED,
            State.QUICK_STOP_ACTIVE,
        ):
            self._fault(EmcyCode.UNDERVOLTAGE)
        if self._overheated and self._error_code != EmcyCode.DRIVE_OVERTEMPERATURE:
            self._fault(EmcyCode.DRIVE_OVERTEMPERATURE)
        self._update_output()

    # -- watchdogs -----------------------------------------------------------------------------

    def _arm(self, *, sync: bool, rpdo: bool) -> None:
        """Start SYNC / RPDO monitoring if the drive is enabled (no-op when already running)."""
        if self._machine.state is _ENABLED and self._port is not None:
            self._watchdog.arm(self._port, sync=sync, rpdo=rpdo)

    # -- NMT, heartbeat, EMCY, transmission ----------------------------------------------------

    def _boot(self) -> None:
        """Boot-up message now (a frame, not a timer: lockstep bring-up), then pre-operational."""
        self._nmt = Nmt.INITIALISING
        self._transmit(0x700 + self.node_id, b"\x00")
        self._set_nmt(Nmt.PRE_OPERATIONAL)
        self._restart_heartbeat(self._raw(Obj.PRODUCER_HEARTBEAT, 0))

    def _restart_heartbeat(self, period_ms: int) -> None:
        self._heartbeat.restart(self._port, period_ms)

    def _send_heartbeat(self) -> None:
        self._transmit(0x700 + self.node_id, bytes((self._nmt,)))

    def _send_emcy(self, code: int, register: int) -> None:
        """EMCY on the COB-ID of 0x1014 (bit 31: not valid), never in NMT *stopped* (CiA 301)."""
        cob = self._raw(Obj.COB_ID_EMCY, 0)
        if self._nmt == Nmt.STOPPED or cob & _COB_INVALID:
            return
        self._transmit(cob & 0x7FF, _EMCY.pack(code, register, _VENDOR_ZERO))

    def _transmit(self, can_id: int, data: bytes) -> None:
        if self._silent or self._port is None:
            return
        # One message object per COB-ID, reused: ports copy a frame when it is sent.
        msg = self._tx_messages.get(can_id)
        if msg is None:
            msg = can.Message(arbitration_id=can_id, is_extended_id=False)
            self._tx_messages[can_id] = msg
        msg.data = bytearray(data)
        msg.dlc = len(data)
        self._port.send(msg)

    def _require_port(self) -> DevicePort:
        if self._port is None:
            raise RuntimeError(f"drive {self.node_id} is not started")
        return self._port

    # -- object dictionary ---------------------------------------------------------------------

    def _entry(self, index: int, subindex: int) -> ODVariable:
        obj = self._od[index]
        return obj if isinstance(obj, ODVariable) else obj[subindex]

    def _on_sdo_read(self, *, index: int, subindex: int, od: ODVariable) -> int | None:
        reader = self._readers.get(index)
        return reader(subindex) if reader is not None else None

    def _on_sdo_write(
        self, *, index: int, subindex: int, od: ODVariable, data: bytes | bytearray
    ) -> None:
        """LocalNode write callback: validate (raise SdoAbortedError to refuse), then act."""
        value = od.decode_raw(bytes(data))
        if isinstance(value, int):
            if od.min is not None and value < od.min:
                raise SdoAbortedError(ABORT_VALUE_TOO_LOW)
            if od.max is not None and value > od.max:
                raise SdoAbortedError(ABORT_VALUE_TOO_HIGH)
        if is_pdo_parameter(index):
            check_pdo_write(self._od, self._raw, index, subindex, int(value))
            self._layout_dirty = True
        writer = self._writers.get(index)
        if writer is not None and isinstance(value, int):
            writer(subindex, value)

    def _raw(self, index: int, subindex: int) -> int:
        value = self._entry(index, subindex).decode_raw(self._node.get_data(index, subindex))
        return int(value)

    def _recompile(self) -> None:
        self._layout = compile_layout(self._od, self._raw, self._tpdo_values, self._value_setter)
        self._layout_dirty = False

    def _tpdo_values(self, objects: tuple[tuple[int, int], ...]) -> Callable[[], tuple[int, ...]]:
        """A getter of the objects' current values, in order, for packing them into a TPDO.

        A mapping of live objects only (the usual one) reads them with one ``attrgetter``.
        """
        names = [_LIVE_ATTRIBUTES[index] for index, _ in objects if index in _LIVE_ATTRIBUTES]
        if len(names) > 1 and len(names) == len(objects):
            return functools.partial(operator.attrgetter(*names), self)
        getters = tuple(self._value_getter(index, sub) for index, sub in objects)
        return lambda: tuple([get() for get in getters])

    def _value_getter(self, index: int, subindex: int) -> Callable[[], int]:
        """A getter of the object's current value, for packing it into a TPDO."""
        attribute = _LIVE_ATTRIBUTES.get(index)
        if attribute is not None:  # position: the SYNC sample, not a fresh one
            return functools.partial(getattr, self, attribute)
        reader = self._readers.get(index)
        if reader is not None:
            return lambda: int(reader(subindex) or 0)
        return lambda: self._raw(index, subindex)

    def _value_setter(self, index: int, subindex: int) -> Callable[[int], None]:
        """A setter for a value received in an RPDO (same checks as an SDO write)."""
        setter = self._setters.get(index)
        if setter is not None:
            return setter
        writer = self._writers.get(index)
        if writer is not None:
            return lambda value: writer(subindex, value)
        od = self._entry(index, subindex)
        store = self._node.data_store

        def store_value(value: int) -> None:
            store.setdefault(index, {})[subindex] = od.encode_raw(value)

        return store_value

    # -- writers -------------------------------------------------------------------------------

    def _write_mode(self, mode: int) -> None:
        if mode not in ACCEPTED_MODES:
            raise SdoAbortedError(ABORT_INVALID_VALUE)
        if mode != self._mode and self._machine.state is State.OPERATION_ENABLED:
            raise SdoAbortedError(ABORT_APPLICATION_DEVICE_STATE)
        self._mode = mode
        self._refresh_statusword()

    def _set_target(self, permille: int) -> None:
        self._target_torque = permille

    def _set_max_torque(self, permille: int) -> None:
        self._max_torque = permille

    def _set_rated(self, mnm: int) -> None:
        self._rated_torque_mnm = mnm
        spec = self.spec
        self._full_scale_mnm = mnm * spec.gear_ratio * spec.efficiency
        self._nm_per_permille = spec.sign * mnm * spec.gear_ratio * spec.efficiency / 1e6

    def _set_quick_stop_option(self, option: int) -> None:
        # 0x605A: 0 disable drive function, 1–4 stop then 'switch on disabled', 5–8 stop and
        # stay in 'quick stop active' (the EDS limits the range).
        self._machine.quick_stop_option = option

    def _set_abort_option(self, option: int) -> None:
        self._abort_option = option

    def _set_sync_cob(self, value: int) -> None:
        if value & (1 << 29) or value & (1 << 30):
            raise SdoAbortedError(ABORT_INVALID_VALUE)  # no 29-bit ids; not a SYNC producer
        self._sync_cob = value & 0x7FF

    def _read_error_history(self, subindex: int) -> int:
        if subindex == 0:
            return len(self._history)
        return self._history[subindex - 1] if subindex <= len(self._history) else 0

    def _write_error_history(self, subindex: int, value: int) -> None:
        if subindex != 0 or value != 0:
            raise SdoAbortedError(ABORT_INVALID_VALUE)  # only "clear the history" is allowed
        self._history.clear()

    def _read_encoder_resolution(self, subindex: int) -> int | None:
        return {0: 2, 1: self.spec.counts_per_rev, 2: 1}.get(subindex)

    def _read_gear_ratio(self, subindex: int) -> int | None:
        ratio = Fraction(self.spec.gear_ratio).limit_denominator(1000)
        return {0: 2, 1: ratio.numerator, 2: ratio.denominator}.get(subindex)

    # -- resets --------------------------------------------------------------------------------

    def _reset_communication(self) -> None:
        """Power-on values of the communication objects 0x1000–0x1FFF (NMT reset comm)."""
        for index in [i for i in self._node.data_store if i < 0x2000]:
            del self._node.data_store[index]
        if self.spec.heartbeat_period is not None:  # the drive's stored 0x1017
            period_ms = round(self.spec.heartbeat_period * 1000.0)
            self._node.data_store[Obj.PRODUCER_HEARTBEAT] = {0: struct.pack("<H", period_ms)}
        self._sync_cob = self._default(Obj.COB_ID_SYNC) & 0x7FF
        self._consumer.configure(self._port, 0)
        self._consumer_cob = -1
        self._layout_dirty = True
        self._recompile()

    def _reset_application(self) -> None:
        """Power-on values of everything (NMT reset node, and construction)."""
        spec = self.spec
        self._node.data_store.clear()
        self._machine = Cia402StateMachine(self._default(Obj.QUICK_STOP_OPTION))
        self._abort_option = self._default(Obj.ABORT_CONNECTION_OPTION)
        self._controlword = 0
        self._mode = self._default(Obj.MODES_OF_OPERATION)
        self._target_torque = 0
        self._torque_demand = 0
        self._limit_active = False
        self._set_rated(round(spec.rated_torque * 1000.0))
        self._max_torque = self._initial_max_torque()
        self._error_code = 0
        self._error_register = 0
        self._history = []
        self._position = 0
        self._velocity = 0
        self._torque_actual = 0
        self._silent = False
        self._overheated = False
        self._power_cut = None
        self._voltage = True
        self._rpdo_pending = None
        self._watchdog.reset()
        self._reset_communication()
        self._refresh_statusword()
        self._update_output()

    def _default(self, index: int, subindex: int = 0) -> int:
        """The EDS default of an integer object."""
        return int(self._entry(index, subindex).default or 0)

    def _initial_max_torque(self) -> int:
        """0x6072 at power-on: the spec's, or the joint's torque limit in ‰, capped at the EDS."""
        od = self._entry(Obj.MAX_TORQUE, 0)
        high = int(od.max) if od.max is not None else 0xFFFF
        spec = self.spec
        if spec.max_torque is not None:
            return min(spec.max_torque, high)
        if spec.torque_limit is not None:
            full_scale = spec.rated_torque * spec.gear_ratio * spec.efficiency
            return min(math.ceil(1000.0 * spec.torque_limit / full_scale), high)
        return int(od.default or 0)


def _ignoring_subindex(setter: Callable[[int], None]) -> Callable[[int, int], None]:
    """The SDO writer of an object without sub-indices: ``writer(subindex, value)``."""
    return lambda subindex, value: setter(value)


def _wrap_int32(value: int) -> int:
    """Two's-complement wraparound of an encoder counter to int32."""
    return (value + (1 << 31)) % _INT32 - (1 << 31)
