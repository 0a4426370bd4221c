"""One simulated CANopen CiA 402 servo drive (cyclic synchronous torque) on a virtual bus port.

:class:`SimDrive` composes the drive's parts, each in its own module:

- the object dictionary from the shipped EDS, with ``canopen``'s SDO server
  (:mod:`virtual_bus.drive_dictionary`);
- the communication objects: NMT and the heartbeat producer (:mod:`virtual_bus.drive_nmt`),
  EMCY and the error history (:mod:`virtual_bus.drive_emcy`), the PDOs
  (:mod:`virtual_bus.drive_pdo_exchange`, layouts in :mod:`virtual_bus.drive_pdo`), the
  heartbeat consumer and the SYNC/RPDO watchdog (:mod:`virtual_bus.drive_timers`);
- the CiA 402 application around the automaton (:mod:`virtual_bus.drive_application`,
  :mod:`virtual_bus.cia402_sim`);
- the coupling to its joint of the plant (:mod:`virtual_bus.drive_plant_coupling`);
- the injected faults (:mod:`virtual_bus.drive_faults`).

What is left here is the wiring and the reactions that join the parts: a frame to the part it is
for, the cycle at SYNC (sample, TPDOs, the pending RPDO, torque out), and what the drive does on
a fault or a lost connection.

Safety as a drive does it: once *operation enabled* has seen a SYNC (an RPDO), a gap of
``sync_timeout`` (``command_timeout``) faults the drive (EMCY 0x8130 / 0x8250, torque off).
NMT *stopped* and resets while enabled act as 0x6007 says (1 = fault 0x8100, 2 = disable
voltage, 3 = quick stop). The heartbeat consumer 0x1016 (one entry: the host) watches the
host's heartbeat once it has seen one; a gap of the consumer time sends EMCY 0x8130 and,
while enabled, applies 0x6007 (1 = fault 0x8130, 2 = disable voltage, 3 = quick stop).
RPDOs are only taken in NMT *operational*, SDO in *pre-operational* and *operational*; the
output torque only flows in *operation enabled* with mode 10 and the power stage up.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from fractions import Fraction
from typing import Any, Protocol

import can
from canopen.sdo import SdoAbortedError
from canopen.sdo.constants import ABORT_INVALID_VALUE

from cia402 import objects
from cia402.emcy import EmcyCode, ErrorRegister
from cia402.objects import Command, NmtState, State
from virtual_bus.drive_application import DriveApplication
from virtual_bus.drive_dictionary import DriveDictionary, Reader, Writer
from virtual_bus.drive_emcy import EmcyProducer
from virtual_bus.drive_faults import (
    DriveFault,
    FaultState,
    FaultTimeline,
    PowerCutMode,
    fault_applies,
)
from virtual_bus.drive_nmt import NmtSlave
from virtual_bus.drive_pdo import RpdoLayout
from virtual_bus.drive_pdo_exchange import PdoExchange
from virtual_bus.drive_plant_coupling import JointPlant, PlantCoupling
from virtual_bus.drive_timers import HeartbeatConsumer, LinkWatchdog
from virtual_bus.errors import VirtualBusOperationError
from virtual_bus.spec import DriveSpec

LOG = logging.getLogger(__name__)
_ENABLED = State.OPERATION_ENABLED
_NS_PER_S = 1_000_000_000
_STOPPED = int(NmtState.STOPPED)
_OPERATIONAL = int(NmtState.OPERATIONAL)
_DISABLE_VOLTAGE = int(Command.DISABLE_VOLTAGE)
_QUICK_STOP = int(Command.QUICK_STOP)
#: States in which a lost DC link is a fault (0x3220) under ``undervoltage``.
_POWERED = (State.SWITCHED_ON, State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE)


class DevicePort(Protocol):
    """What a device needs from its attachment to a bus (see :mod:`virtual_bus.port`)."""

    def send(self, msg: can.Message) -> None:
        """Transmit ``msg`` at the port's current time."""

    def now_ns(self) -> int:
        """The port's clock, ns."""

    def schedule(self, t_ns: int, callback: Callable[[], None]) -> Any:
        """Run ``callback()`` at ``t_ns``; returns a handle with ``cancel()``."""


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
        self._fault_specs = tuple(f for f in faults if fault_applies(f, spec.joint))
        self._timeline = FaultTimeline((), 0)
        self._port: DevicePort | None = None
        self._sdo_rx = objects.COB_SDO_RX + spec.node_id
        self._sync_cob = objects.COB_SYNC
        self._tx_messages: dict[int, can.Message] = {}
        self._dictionary = DriveDictionary(spec.node_id, spec.eds, self._transmit)
        self._nmt = NmtSlave(spec.node_id, self._transmit, self)
        self._emcy = EmcyProducer(self._transmit, self._dictionary.raw, self._nmt_state)
        self._faults = FaultState()
        self._app = DriveApplication(self._faults, self._emcy, self._state_changed)
        self._coupling = PlantCoupling(spec, plant, self._plant_failed)
        self._pdo = PdoExchange(self._dictionary, self._app, self._transmit)
        self._watchdog = LinkWatchdog(
            round(spec.sync_timeout * _NS_PER_S),
            round(spec.command_timeout * _NS_PER_S),
            self._fault,
        )
        self._consumer = HeartbeatConsumer(self._host_heartbeat_lost)
        self._consumer_cob = -1
        readers, setters, writers = self._object_handlers()
        self._pdo.bind(readers, setters, writers)
        self._dictionary.bind(readers, writers, self._pdo.invalidate)
        self._dc_link_mv = self._dictionary.default(objects.DC_LINK_VOLTAGE.index)
        self._reset_application()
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
        self._timeline = FaultTimeline(self._fault_specs, origin_ns)
        for t_ns in self._timeline.boundaries():
            port.schedule(t_ns, self._update_faults)
        self._update_faults()

    @property
    def nmt_state(self) -> int:
        """NMT state as in the heartbeat (:class:`~cia402.objects.NmtState`)."""
        return self._nmt.state

    @property
    def state(self) -> State:
        """CiA 402 state."""
        return self._app.machine.state

    @property
    def statusword(self) -> int:
        """Statusword 0x6041 now."""
        return self._app.statusword

    @property
    def error_code(self) -> int:
        """0x603F: the code of the present fault, 0 without one."""
        return self._app.error_code

    @property
    def consumer_node(self) -> int:
        """The node whose heartbeat 0x1016 watches (0: none)."""
        return self._consumer.node

    # -- frames in -----------------------------------------------------------------------------

    def on_frame(self, msg: can.Message) -> None:
        """Port callback: one received frame, at its end time. RT-safe (no blocking)."""
        if self._faults.silent or msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return
        can_id = msg.arbitration_id
        if can_id == objects.COB_NMT:
            self._nmt.on_command(msg.data)
            return
        if can_id == self._consumer_cob:
            self._consumer.beat()
            return
        nmt = self._nmt.state
        if nmt == _STOPPED:
            return
        if can_id == self._sync_cob:
            self._on_sync()
            return
        if nmt == _OPERATIONAL:
            rpdo = self._pdo.rpdo(can_id)
            if rpdo is not None:
                self._on_rpdo(rpdo, msg.data)
                return
        if can_id == self._sdo_rx:
            self._dictionary.notify(can_id, msg.data, msg.timestamp)

    def _on_sync(self) -> None:
        port = self._require_port()
        if self.on_first_sync is not None:
            hook, self.on_first_sync = self.on_first_sync, None
            hook(port.now_ns())
        t_ns = port.now_ns()  # after the hook: on the wall clock, time has moved on
        self._watchdog.last_sync_ns = t_ns
        self._sample(t_ns, self._timeline.take_glitch(t_ns))
        applied = False
        if self._nmt.state == _OPERATIONAL:
            self._pdo.send_tpdos()
            applied = self._pdo.apply_pending()
        self._update_output()
        # Monitoring starts with the first SYNC (RPDO) that finds or brings the drive enabled.
        self._arm(sync=True, rpdo=applied)

    def _on_rpdo(self, rpdo: RpdoLayout, data: bytearray) -> None:
        if len(data) < rpdo.size:
            return  # CiA 301: a too-short PDO is not processed (it is not a valid command)
        self._watchdog.last_rpdo_ns = self._require_port().now_ns()
        if self._pdo.receive(rpdo, data):
            self._update_output()
        self._arm(sync=False, rpdo=True)

    # -- plant ---------------------------------------------------------------------------------

    def _sample(self, t_ns: int, glitch: int) -> None:
        app = self._app
        app.position, app.velocity, app.torque_actual = self._coupling.sample(t_ns, glitch)

    def _fresh_position(self) -> int:
        """Position for an SDO read: a fresh sample (drives sample continuously)."""
        self._sample(self._require_port().now_ns(), 0)
        return self._app.position

    def _update_output(self) -> None:
        """Set the plant's torque from the target, the state, the mode and the power stage."""
        port = self._port
        self._coupling.command(self._app.demand(), None if port is None else port.now_ns())

    def _plant_failed(self, exc: VirtualBusOperationError) -> None:
        """The mechanism broke (PlantError): the motor is blocked, for good."""
        if not self._faults.blocked:
            LOG.error("drive %d: the mechanism failed: %s", self.node_id, exc)
            self._faults.blocked = True
        if self._app.machine.state is not State.FAULT:  # also after a reset node
            self._fault(EmcyCode.MOTOR_BLOCKED)

    # -- faults and lost connections -----------------------------------------------------------

    def _state_changed(self) -> None:
        self._watchdog.disarm()
        self._update_output()

    def _fault(self, code: int) -> None:
        """Enter *fault* with ``code`` (see :meth:`DriveApplication.fault`)."""
        self._app.fault(code)

    def _update_faults(self) -> None:
        """Re-evaluate the injected fault windows at the port's time (timer callback)."""
        faults = self._faults
        faults.update(self._timeline, self._require_port().now_ns())
        app = self._app
        app.refresh_statusword()
        if faults.power_cut is PowerCutMode.UNDERVOLTAGE and app.machine.state in _POWERED:
            self._fault(EmcyCode.DC_LINK_UNDER_VOLTAGE)
        if faults.overheated and app.error_code != EmcyCode.EXCESS_TEMPERATURE_DRIVE:
            self._fault(EmcyCode.EXCESS_TEMPERATURE_DRIVE)
        self._update_output()

    def connection_lost(self) -> None:
        """0x6007 on NMT stopped / reset while the drive is enabled (CiA 402)."""
        app = self._app
        if app.machine.state is not State.OPERATION_ENABLED or app.abort_option == 0:
            return
        if app.abort_option == 1:
            self._fault(EmcyCode.COMMUNICATION)
        elif app.abort_option == 2:
            app.apply_controlword(_DISABLE_VOLTAGE)
        else:
            app.apply_controlword(_QUICK_STOP)

    def _host_heartbeat_lost(self) -> None:
        """0x1016 consumer timeout: EMCY 0x8130, then the 0x6007 reaction while enabled."""
        app = self._app
        if app.machine.state is State.OPERATION_ENABLED and app.abort_option == 1:
            self._fault(EmcyCode.HEARTBEAT_ERROR)
            return
        register = app.error_register | ErrorRegister.COMMUNICATION
        self._emcy.send(EmcyCode.HEARTBEAT_ERROR, register)
        self.connection_lost()

    def _arm(self, *, sync: bool, rpdo: bool) -> None:
        """Start SYNC / RPDO monitoring if the drive is enabled (no-op when already running)."""
        if self._app.machine.state is _ENABLED and self._port is not None:
            self._watchdog.arm(self._port, sync=sync, rpdo=rpdo)

    # -- NMT (the hooks of NmtSlave) -----------------------------------------------------------

    def nmt_changed(self) -> None:
        """A new NMT state: an RPDO waiting for SYNC is dropped."""
        self._pdo.drop_pending()

    def reset_node(self) -> None:
        """NMT reset node: power-on values of everything, boot-up, the fault windows again."""
        self._reset_application()
        self._boot()
        self._update_faults()

    def reset_communication(self) -> None:
        """NMT reset communication: power-on values of 0x1000–0x1FFF, boot-up."""
        self._reset_communication()
        self._boot()

    def _boot(self) -> None:
        heartbeat_ms = self._dictionary.raw(objects.HEARTBEAT_PRODUCER.index, 0)
        self._nmt.boot(self._port, heartbeat_ms)

    # -- transmission --------------------------------------------------------------------------

    def _transmit(self, can_id: int, data: bytes) -> None:
        if self._faults.silent or self._port is None:
            return
        # One message object per COB-ID, reused: ports copy a frame when it is sent.
        msg = self._tx_messages.get(can_id)
        if msg is None:
            msg = can.Message(arbitration_id=can_id, is_extended_id=False)
            self._tx_messages[can_id] = msg
        msg.data = bytearray(data)
        msg.dlc = len(data)
        self._port.send(msg)

    def _nmt_state(self) -> int:
        return self._nmt.state

    def _require_port(self) -> DevicePort:
        if self._port is None:
            raise RuntimeError(f"drive {self.node_id} is not started")
        return self._port

    # -- object dictionary access --------------------------------------------------------------

    def _object_handlers(
        self,
    ) -> tuple[dict[int, Reader], dict[int, Callable[[int], None]], dict[int, Writer]]:
        """SDO readers of the live objects, RPDO/SDO setters and SDO writers, by index."""
        app = self._app
        emcy = self._emcy
        readers: dict[int, Reader] = {
            objects.ERROR_REGISTER.index: lambda sub: app.error_register,
            objects.PREDEFINED_ERROR_FIELD.index: emcy.read_history,
            objects.ERROR_CODE.index: lambda sub: app.error_code,
            objects.CONTROLWORD.index: lambda sub: app.controlword,
            objects.STATUSWORD.index: lambda sub: app.statusword,
            objects.MODES_OF_OPERATION.index: lambda sub: app.mode,
            objects.MODES_OF_OPERATION_DISPLAY.index: lambda sub: app.mode,
            objects.POSITION_ACTUAL.index: lambda sub: self._fresh_position(),
            objects.VELOCITY_ACTUAL.index: lambda sub: app.velocity,
            objects.TARGET_TORQUE.index: lambda sub: app.target_torque,
            objects.MAX_TORQUE.index: lambda sub: app.max_torque,
            objects.TORQUE_DEMAND.index: lambda sub: app.torque_demand,
            objects.RATED_TORQUE.index: lambda sub: app.rated_torque_mnm,
            objects.TORQUE_ACTUAL.index: lambda sub: app.torque_actual,
            objects.DC_LINK_VOLTAGE.index: lambda sub: (
                self._dc_link_mv if self._faults.voltage else 0
            ),
            objects.POSITION_ENCODER_RESOLUTION.index: self._read_encoder_resolution,
            objects.GEAR_RATIO.index: self._read_gear_ratio,
            objects.QUICK_STOP_OPTION.index: lambda sub: app.machine.quick_stop_option,
            objects.ABORT_CONNECTION_OPTION.index: lambda sub: app.abort_option,
        }
        # Writers of objects without sub-indices take the value only: an RPDO calls them as is.
        setters: dict[int, Callable[[int], None]] = {
            objects.CONTROLWORD.index: app.apply_controlword,
            objects.MODES_OF_OPERATION.index: app.write_mode,
            objects.TARGET_TORQUE.index: app.set_target,
            objects.MAX_TORQUE.index: app.set_max_torque,
            objects.RATED_TORQUE.index: self._set_rated,
            objects.QUICK_STOP_OPTION.index: app.set_quick_stop_option,
            objects.ABORT_CONNECTION_OPTION.index: app.set_abort_option,
            objects.HEARTBEAT_PRODUCER.index: self._restart_heartbeat,
            objects.COB_ID_SYNC.index: self._set_sync_cob,
        }
        writers: dict[int, Writer] = {
            objects.PREDEFINED_ERROR_FIELD.index: emcy.write_history,
            objects.CONSUMER_HEARTBEAT.index: self._set_consumer,
            **{index: _ignoring_subindex(setter) for index, setter in setters.items()},
        }
        return readers, setters, writers

    # -- writers of communication and scaling objects ------------------------------------------

    def _set_rated(self, mnm: int) -> None:
        self._app.rated_torque_mnm = mnm
        self._coupling.set_rated_torque(mnm)

    def _restart_heartbeat(self, period_ms: int) -> None:
        self._nmt.restart_heartbeat(self._port, period_ms)

    def _set_consumer(self, subindex: int, entry: int) -> None:
        if subindex != 1:
            raise SdoAbortedError(ABORT_INVALID_VALUE)  # sub 0 is read-only (one entry)
        self._consumer.configure(self._port, entry)
        self._consumer_cob = self._consumer.cob_id

    def _set_sync_cob(self, value: int) -> None:
        if value & objects.COB_ID_EXTENDED or value & objects.SYNC_COB_ID_GENERATE:
            raise SdoAbortedError(ABORT_INVALID_VALUE)  # no 29-bit ids; not a SYNC producer
        self._sync_cob = value & objects.COB_ID_11BIT_MASK

    def _read_encoder_resolution(self, subindex: int) -> int | None:
        return {0: 2, 1: self.spec.counts_per_rev, 2: 1}.get(subindex)

    def _read_gear_ratio(self, subindex: int) -> int | None:
        ratio = Fraction(self.spec.gear_ratio).limit_denominator(1000)
        return {0: 2, 1: ratio.numerator, 2: ratio.denominator}.get(subindex)

    # -- resets --------------------------------------------------------------------------------

    def _reset_communication(self) -> None:
        """Power-on values of the communication objects 0x1000–0x1FFF (NMT reset comm)."""
        period = self.spec.heartbeat_period  # the drive's stored 0x1017
        self._dictionary.reset_communication(
            None if period is None else round(period * 1000.0)
        )
        self._sync_cob = (
            self._dictionary.default(objects.COB_ID_SYNC.index) & objects.COB_ID_11BIT_MASK
        )
        self._consumer.configure(self._port, 0)
        self._consumer_cob = -1
        self._pdo.recompile()

    def _reset_application(self) -> None:
        """Power-on values of everything (NMT reset node, and construction)."""
        spec = self.spec
        dictionary = self._dictionary
        dictionary.reset_application()
        app = self._app
        app.power_on(
            dictionary.default(objects.QUICK_STOP_OPTION.index),
            dictionary.default(objects.ABORT_CONNECTION_OPTION.index),
            dictionary.default(objects.MODES_OF_OPERATION.index),
        )
        self._set_rated(round(spec.rated_torque * 1000.0))
        app.max_torque = self._initial_max_torque()
        self._emcy.history.clear()
        self._faults.reset()
        self._pdo.drop_pending()
        self._watchdog.reset()
        self._reset_communication()
        app.refresh_statusword()
        self._update_output()

    def _initial_max_torque(self) -> int:
        """0x6072 at power-on: the spec's, or the joint's torque limit in ‰, capped at the EDS."""
        od = self._dictionary.entry(objects.MAX_TORQUE.index, 0)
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
