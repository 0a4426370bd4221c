"""All CiA 402 drives on one bus: bring-up, the cyclic API of the gateway loop, shutdown.

Threading: :meth:`DriveGroup.bring_up`, :meth:`~DriveGroup.safe_stop` and
:meth:`~DriveGroup.shutdown` run a ``canopen`` Notifier on the bus for their
SDO transfers and stop it (never the bus) before they return. Between them the
bus belongs to the gateway's one loop thread, which reads it directly and hands
each frame to :meth:`~DriveGroup.on_frame` (python-can buses are single-consumer).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Final

import can
import canopen
from can.broadcastmanager import CyclicSendTaskABC

from cia402 import objects
from cia402.frames import CAN_ERR_BUSOFF
from drivers.cia402 import bringup, protection
from drivers.cia402.busload import BusLoad, bus_load, check_bus_load
from drivers.cia402.drive import (
    HEALTH_OK,
    Cia402Drive,
    Counters,
    Feedback,
    FeedbackSnapshot,
    Health,
    HealthStatus,
    Reason,
)
from drivers.cia402.host_heartbeat import HostHeartbeat
from drivers.cia402.listener import NOTIFIER_POLL_S, BusOffWatch, ReceiveErrors
from drivers.cia402.safe_stop import (
    NodeOutcome,
    StopClock,
    StopSettings,
    WallClock,
    run_safe_stop,
)
from drivers.cia402.settings import DriveSettings, JointConfig
from drivers.cia402.units import JointUnits
from drivers.errors import BringUpError, CommandError, DriveConfigError, DriveStateError
from drivers.events import EventSink, Level

_NAME: Final = "cia402.group"


#: Error frames tolerated within one second before the bus counts as failing.
_ERROR_FRAMES_PER_S: Final = 50
_NS_PER_S: Final = 1_000_000_000


def _rpdo_message(cob_id: int, data: bytearray) -> can.Message:
    """The RPDO1 message of one drive, built once at bring-up around the drive's own buffer
    (python-can keeps a bytearray it is given, so each cycle's encode is what is sent)."""
    return can.Message(arbitration_id=cob_id, data=data, is_extended_id=False)


class CommandResult:
    """What :meth:`DriveGroup.write_torques` did this cycle (one object per group, refilled).

    :ivar clamped: the final torque clamp fired on some joint.
    :ivar torque_cmd_raw: the target torques 0x6071 sent, ‰ per drive (the group's live list).
    """

    __slots__ = ("clamped", "torque_cmd_raw")

    def __init__(self, torque_cmd_raw: list[int]) -> None:
        self.clamped = False
        self.torque_cmd_raw = torque_cmd_raw


class ErrorFrames:
    """CAN error frames of one bus: bus-off at once, else too many within one second."""

    __slots__ = ("_times",)

    def __init__(self) -> None:
        self._times: list[int] = []

    def on_error_frame(self, error_class: int, t_ns: int) -> Health | None:
        """Take one error frame (its id is the error class); a STOP health when it ends the run."""
        if error_class & CAN_ERR_BUSOFF:
            return Health(
                HealthStatus.STOP, Reason.BUS_OFF, None, "the CAN controller reports bus-off"
            )
        window = self._times
        window.append(t_ns)
        while window and window[0] < t_ns - _NS_PER_S:
            window.pop(0)
        if len(window) > _ERROR_FRAMES_PER_S:
            return Health(
                HealthStatus.STOP, Reason.BUS_ERROR, None, f"{len(window)} error frames within 1 s"
            )
        return None


class DriveGroup:
    """The drives of one CAN bus, in joint order.

    :param bus: an open python-can bus (SocketCAN ``can0``, or ``virtual_bus``).
    :param joints: one entry per joint, in Jacobian column order.
    :param settings: settings shared by all drives.
    :param events: where bring-up steps, state changes and faults are reported.
    :param clock: what the safe stop waits on (the loop's clock: simulated in lockstep);
        the wall clock when omitted.
    :raises DriveConfigError: no joints, duplicate node ids or names, the host's node id
        used by a drive.
    :raises BusLoadError: the configuration's worst-case bus load is above the ceiling.
    :raises BringUpError: the vendor EDS cannot be read (step ``load EDS``).
    """

    def __init__(
        self,
        bus: can.BusABC,
        joints: Sequence[JointConfig],
        settings: DriveSettings,
        events: EventSink,
        clock: StopClock | None = None,
    ) -> None:
        if not joints:
            raise DriveConfigError("no joints configured")
        node_ids = [joint.node_id for joint in joints]
        if len(set(node_ids)) != len(node_ids):
            raise DriveConfigError(f"duplicate node ids in {node_ids}")
        if settings.host_node_id in node_ids:
            raise DriveConfigError(
                f"host node id {settings.host_node_id} is also a drive's node id"
            )
        names = [joint.name for joint in joints]
        if len(set(names)) != len(names):
            raise DriveConfigError(f"duplicate joint names in {names}")
        self.bus = bus
        self.joints: tuple[JointConfig, ...] = tuple(joints)
        self.settings = settings
        self.events = events
        self._clock: StopClock = clock if clock is not None else WallClock()
        #: per node, what the last safe stop / shutdown achieved (empty before one ran)
        self.stop_outcomes: list[NodeOutcome] = []
        #: per node id, what protects the drive when the host goes silent (set by bring-up)
        self.protection: dict[int, str] = {}
        self.host_heartbeat = HostHeartbeat(
            bus, settings.host_node_id, settings.host_heartbeat_period_s
        )
        #: worst-case load of this configuration (checked against the ceiling here)
        self.bus_load: BusLoad = bus_load(
            len(joints),
            settings.period_s,
            settings.bitrate,
            settings.tpdo2,
            settings.heartbeat_period_s,
        )
        check_bus_load(self.bus_load, settings.bus_load_ceiling)
        self._dictionaries = [
            bringup.load_dictionary(settings, joint.node_id) for joint in self.joints
        ]
        #: the SYNC frame (COB-ID 0x080, no data) for the gateway's own sends
        self.sync_message = can.Message(
            arbitration_id=objects.COB_SYNC, data=b"", is_extended_id=False
        )
        self._feedback = Feedback(len(self.joints))
        self._snapshot = FeedbackSnapshot(self._feedback)
        self._command = CommandResult(self._feedback.torque_cmd_raw)
        self._error_frames = ErrorFrames()
        self._rpdo_messages: list[can.Message] = []
        self._counters = Counters()
        self._drives: list[Cia402Drive] = []
        self._dispatch: dict[int, Callable[[bytearray, int], None]] = {}
        self._stop_health: Health | None = None
        self._sync_task: CyclicSendTaskABC | None = None
        self._brought_up = False
        self._shut_down = False
        self._enabled_nodes: list[int] = []
        self._receive_errors = ReceiveErrors()
        self._bus_off_watch = BusOffWatch()

    # --- feedback views (live lists, updated in place) ---------------------------
    @property
    def q(self) -> list[float]:
        """Latest joint angles at the output axes, rad, one per joint (live list)."""
        return self._feedback.q

    @property
    def statusword(self) -> list[int]:
        """Latest statuswords 0x6041 (live list)."""
        return self._feedback.statusword

    @property
    def position_raw(self) -> list[int]:
        """Latest position actual values 0x6064, increments (live list)."""
        return self._feedback.position_raw

    @property
    def torque_actual_raw(self) -> list[int]:
        """Latest torque actual values 0x6077, ‰ of rated motor torque (live list)."""
        return self._feedback.torque_actual_raw

    @property
    def torque_actual(self) -> list[float]:
        """Latest torque actual values at the output axes, N·m (live list)."""
        return self._feedback.torque_actual

    @property
    def velocity_raw(self) -> list[int]:
        """Latest velocity actual values 0x606C, increments/s; TPDO2 only (live list)."""
        return self._feedback.velocity_raw

    @property
    def torque_cmd_raw(self) -> list[int]:
        """Target torques 0x6071 sent by the last :meth:`write_torques`, ‰ (live list)."""
        return self._feedback.torque_cmd_raw

    @property
    def controlword(self) -> list[int]:
        """Controlwords 0x6040 sent by the last :meth:`write_torques` (live list)."""
        return self._feedback.controlword

    @property
    def fresh(self) -> list[bool]:
        """Whether each drive's TPDO1 arrived since :meth:`begin_cycle` (live list)."""
        return self._feedback.fresh

    @property
    def feedback_complete(self) -> bool:
        """Every drive's TPDO1 arrived this cycle. RT-safe."""
        return self._feedback.fresh_count == len(self.joints)

    @property
    def counters(self) -> dict[str, int]:
        """Snapshot of the counters: tpdo1, tpdo2, heartbeats, emcy, bad_length, unknown_id,
        error_frames, clamps, non_finite, faults, resets, send_errors."""
        return self._counters.as_dict()

    @property
    def clamp_count(self) -> int:
        """Times the final torque clamp fired so far (RT-safe: no snapshot is built)."""
        return self._counters.clamps

    # --- bring-up -----------------------------------------------------------------
    def bring_up(self) -> None:
        """Bring every drive to 'operation enabled', in two phases.

        First each drive is configured (reset communication, boot-up, checks, mode,
        PDO mapping, torque limits, periods) and its protection armed (0x1016, 0x6007), then
        one host heartbeat is sent (:func:`~drivers.cia402.bringup.beat_after_arming`), then
        each drive is started (NMT start and the state machine). Blocking; not RT-safe. On
        failure, drives already started are disabled again (best effort) before the error
        propagates.

        :raises BringUpTimeout: a step got no answer in time (names node and step).
        :raises MappingMismatchError: a PDO mapping read back differently.
        :raises BringUpError: a check failed or a drive refused a write.
        :raises DriveStateError: when called twice.
        """
        if self._brought_up or self._shut_down:
            raise DriveStateError("bring_up() may run once, before shutdown()")
        self._event(
            Level.INFO,
            f"bring-up of {len(self.joints)} drive(s); worst-case bus load "
            f"{self.bus_load.load * 100:.1f} % ({self.bus_load.detail})",
        )
        self._start_host_heartbeat()
        network, notifier, steps = self._open_network()
        try:
            facts = [
                bringup.configure(step, joint)
                for step, joint in zip(steps, self.joints, strict=True)
            ]
            for step in steps:
                self.protection[step.node_id] = protection.arm(step)
            bringup.beat_after_arming(steps[0], self.host_heartbeat.beat_now)
            self._event(Level.INFO, "host heartbeat sent once every consumer was armed")
            for step in steps:
                self._enabled_nodes.append(step.node_id)
                bringup.start(step)
        except BaseException:
            self._close_network(network, notifier)
            self._stop_nodes(self._enabled_nodes)
            self._enabled_nodes.clear()  # disabled now: shutdown() need not do it again
            self.host_heartbeat.stop()
            raise
        self._close_network(network, notifier)
        for index, (joint, fact) in enumerate(zip(self.joints, facts, strict=True)):
            units = JointUnits(
                joint.counts_per_rev,
                joint.gear_ratio,
                joint.sign,
                joint.offset,
                fact.rated_torque_mNm,
                joint.efficiency,
            )
            drive = Cia402Drive(
                index,
                joint,
                units,
                self.settings,
                self._feedback,
                self._counters,
                self.events,
                self._on_drive_stop,
            )
            self._drives.append(drive)
            # One Message per drive over the drive's RPDO1 buffer, sent every cycle: the
            # buses copy or encode a frame before send() returns (python-can's interfaces
            # build their own frame, virtual_bus.Medium.submit copies, the log tap encodes
            # it at once), so nothing keeps the object past the send.
            self._rpdo_messages.append(_rpdo_message(drive.rpdo1_cob, drive.rpdo1_data))
        self._build_dispatch()
        self._brought_up = True
        self._event(Level.INFO, "all drives in 'operation enabled'")
        self._event(Level.INFO, f"drive-side protection: {self.protection_line()}")

    def protection_line(self) -> str:
        """One line: per node, what stops the drive when the host goes silent."""
        return "; ".join(f"node {node}: {text}" for node, text in self.protection.items())

    def _start_host_heartbeat(self) -> None:
        settings = self.settings
        try:
            self.host_heartbeat.start()
        except can.CanError as exc:
            raise BringUpError(
                settings.host_node_id, "host heartbeat", f"send_periodic failed: {exc}"
            ) from exc
        self._event(
            Level.INFO,
            f"host heartbeat 0x{self.host_heartbeat.message.arbitration_id:03X} every "
            f"{settings.host_heartbeat_period_s * 1e3:g} ms (python-can send_periodic)",
        )

    def _open_network(
        self,
    ) -> tuple[canopen.Network, can.Notifier, list[bringup.NodeSteps]]:
        network = canopen.Network(self.bus)
        self._receive_errors = ReceiveErrors()
        watch = self._bus_off_watch
        notifier = can.Notifier(
            self.bus, [*network.listeners, self._receive_errors, watch], timeout=NOTIFIER_POLL_S
        )
        network.notifier = notifier
        steps = []
        for joint, dictionary in zip(self.joints, self._dictionaries, strict=True):
            node = canopen.RemoteNode(joint.node_id, dictionary)
            # per-instance, so canopen's class-wide default stays untouched
            node.sdo.RESPONSE_TIMEOUT = self.settings.sdo_timeout_s
            network.add_node(node)
            step = bringup.NodeSteps(node, self.settings, self.events)
            step.clock = self._clock
            step.bus_state = watch
            steps.append(step)
        return network, notifier, steps

    def _close_network(self, network: canopen.Network, notifier: can.Notifier) -> None:
        notifier.stop()
        network.notifier = None
        for node_id in list(network):
            del network[node_id]
        error = self._receive_errors.error
        if error is not None:
            self._event(Level.ERROR, f"receiving failed while SDO ran: {error}")
        if self._bus_off_watch.bus_offs:
            self._event(
                Level.WARN,
                f"the CAN controller reported bus-off {self._bus_off_watch.bus_offs} time(s) "
                "while SDO ran: check wiring, termination and bit rate before a powered run",
            )

    def _build_dispatch(self) -> None:
        for drive in self._drives:
            node = drive.node_id
            self._dispatch[objects.COB_TPDO1 + node] = drive.on_tpdo1
            if self.settings.tpdo2:
                self._dispatch[objects.COB_TPDO2 + node] = drive.on_tpdo2
            self._dispatch[objects.COB_HEARTBEAT + node] = drive.on_heartbeat
            self._dispatch[objects.COB_EMCY + node] = drive.on_emcy

    # --- the cycle ----------------------------------------------------------------
    def begin_cycle(self) -> None:
        """Mark every drive's feedback as not yet received this cycle. RT-safe."""
        self._feedback.begin_cycle()

    def on_frame(self, msg: can.Message, t_ns: int) -> Health | None:
        """Dispatch one received frame: TPDO1/2, heartbeat, EMCY; count the rest. RT-safe.

        A frame with an unexpected length is counted as ``bad_length``, one with an id
        no drive owns as ``unknown_id``, an error frame as ``error_frames``; none of
        them is decoded.

        :param msg: the frame as read from the bus.
        :param t_ns: its time on the loop's clock, ns.
        :return: a STOP health when the frame ends the run at once (an error frame
            reporting bus-off, or more than 50 error frames within 1 s), else None.
        """
        if msg.is_error_frame:
            self._counters.error_frames += 1
            return self._error_frames.on_error_frame(msg.arbitration_id, t_ns)
        handler = None
        if not (msg.is_extended_id or msg.is_remote_frame):
            handler = self._dispatch.get(msg.arbitration_id)
        if handler is None:
            self._counters.unknown_id += 1
            return None
        handler(msg.data, t_ns)
        return None

    def read(self, t_ns: int) -> FeedbackSnapshot:
        """This cycle's feedback and the group's health (:meth:`health`) at ``t_ns``. RT-safe.

        The same object every cycle, refilled (see :class:`FeedbackSnapshot`).
        """
        snapshot = self._snapshot
        snapshot.refill(self._feedback, self.health(t_ns))
        return snapshot

    def write_torques(self, tau: Sequence[float], t_ns: int) -> CommandResult:
        """Send this cycle's RPDO1 to every drive. RT-safe.

        Each torque is clamped at its joint's limit (counted, ERROR event when it
        fires), converted to ‰, and sent with the controlword the drive's state needs
        now; drives that are faulted, recovering or stopped get zero torque. A send
        failure is counted and stops the group.

        :param tau: output-axis torques, N·m, one per joint.
        :param t_ns: this cycle's time, ns.
        :return: what was sent (the same object every cycle, refilled).
        :raises CommandError: when ``tau`` has the wrong length.
        :raises DriveStateError: before :meth:`bring_up`.
        """
        drives = self._drives
        if len(tau) != len(self.joints):
            raise CommandError(f"{len(tau)} torques for {len(self.joints)} joints")
        if not drives:
            raise DriveStateError("write_torques() before bring_up()")
        stamp = t_ns * 1e-9
        send = self.bus.send
        messages = self._rpdo_messages
        clamps = self._counters.clamps
        for i, drive in enumerate(drives):
            drive.encode(tau[i], t_ns)  # into the buffer under messages[i]
            msg = messages[i]
            msg.timestamp = stamp
            try:
                send(msg)
            except can.CanError as exc:
                self._counters.send_errors += 1
                self._event(Level.ERROR, f"RPDO1 to node {drive.node_id} not sent: {exc}")
                self._on_drive_stop(
                    Health(
                        HealthStatus.STOP,
                        Reason.BUS_ERROR,
                        drive.node_id,
                        f"node {drive.node_id}: RPDO1 not sent: {exc}",
                    )
                )
        command = self._command
        command.clamped = self._counters.clamps != clamps
        return command

    def health(self, t_ns: int) -> Health:
        """The group's health now: STOP wins, then RECOVERING, else OK. RT-safe.

        STOP (sticky) on: a fault with ``on_fault="safe_stop"`` or its retries
        exhausted, heartbeat loss, an NMT state change, a drive leaving 'operation
        enabled', a failed send, or :meth:`safe_stop`.

        :param t_ns: the cycle's time, ns (heartbeat ages are measured against it).
        """
        if self._stop_health is not None:
            return self._stop_health
        result = HEALTH_OK
        for drive in self._drives:
            health = drive.health(t_ns)
            if health.status is HealthStatus.STOP:
                return health
            if health.status is HealthStatus.RECOVERING and result is HEALTH_OK:
                result = health
        if self._stop_health is not None:
            return self._stop_health
        return result

    def _on_drive_stop(self, health: Health) -> None:
        if self._stop_health is None:
            self._stop_health = health
            self._event(Level.ERROR, f"safe stop of all drives ({health.reason}): {health.detail}")
        for drive in self._drives:
            drive.halt()

    # --- SYNC ---------------------------------------------------------------------
    def start_kernel_sync(self, period_s: float) -> CyclicSendTaskABC:
        """Produce SYNC through python-can's ``send_periodic`` (BCM on SocketCAN).

        The task is stopped by :meth:`shutdown` / :meth:`safe_stop`.

        :param period_s: SYNC period, s, > 0.
        :raises DriveConfigError: when ``period_s`` is not > 0.
        :raises DriveStateError: when a SYNC task already runs.
        """
        if not period_s > 0.0:
            raise DriveConfigError(f"SYNC period must be > 0 s, got {period_s}")
        if self._sync_task is not None:
            raise DriveStateError("a kernel SYNC task already runs")
        self._sync_task = self.bus.send_periodic(self.sync_message, period_s)
        self._event(Level.INFO, f"kernel SYNC every {period_s * 1e3:g} ms")
        return self._sync_task

    # --- stopping -----------------------------------------------------------------
    def safe_stop(self, t_ns: int) -> None:
        """Stop safely now: zero torque, disable every drive, NMT pre-operational.

        Idempotent, never raises for a dead bus (logs instead). Not RT-safe: it uses
        SDO transfers, so call it from the loop thread once the cycle has stopped.

        :param t_ns: the time of the decision, ns (for the event text).
        """
        if self._stop_health is None:
            self._on_drive_stop(
                Health(
                    HealthStatus.STOP,
                    Reason.REQUESTED,
                    None,
                    f"safe stop requested at {t_ns / 1e9:.6f} s",
                )
            )
        self.shutdown()

    def shutdown(self) -> None:
        """Disable every drive (:mod:`drivers.cia402.safe_stop`): the kernel SYNC task stopped,
        RPDO quick stop with zero torque for a few periods, then per node by SDO: target torque
        0, disable voltage, statusword confirmed; NMT pre-operational. Idempotent; never raises
        for a dead bus (reports per node in :attr:`stop_outcomes` and events). Not RT-safe.
        """
        if self._shut_down:
            return
        self._shut_down = True
        try:
            for drive in self._drives:
                drive.halt()
            self._stop_sync()
            if self._brought_up:
                self._stop_nodes([drive.node_id for drive in self._drives])
            elif self._enabled_nodes:
                self._stop_nodes(self._enabled_nodes)
        finally:
            # Last, even if the stop failed: the drives' consumers time out on a host that is
            # gone, after the stop.
            self.host_heartbeat.stop()
        self._event(Level.INFO, "shutdown complete")

    def _stop_nodes(self, node_ids: Sequence[int]) -> None:
        if not node_ids:
            return
        settings = self.settings
        self.stop_outcomes = run_safe_stop(
            self.bus,
            [(node, objects.COB_RPDO1 + node) for node in node_ids],
            self.sync_message,
            self._clock,
            StopSettings(
                period_ns=round(settings.period_s * 1e9),
                sdo_timeout_ns=round(settings.safe_stop_sdo_timeout_s * 1e9),
                attempts=settings.stop_sdo_attempts,
                timeout_ns=round(settings.safe_stop_timeout_s * 1e9),
            ),
            self.events,
        )

    def _stop_sync(self) -> None:
        if self._sync_task is not None:
            try:
                self._sync_task.stop()
            except can.CanError as exc:
                self._event(Level.ERROR, f"kernel SYNC task did not stop cleanly: {exc}")
            self._sync_task = None

    # --- facts --------------------------------------------------------------------
    def constants(self) -> list[dict[str, Any]]:
        """Per node, for the MCAP ``psmc_hil.drives`` metadata: node_id, name,
        rated_torque_mNm, gear_ratio, counts_per_rev, sign, offset, efficiency, torque_limit.

        :raises DriveStateError: before :meth:`bring_up` (the rated torque is read there).
        """
        if not self._drives:
            raise DriveStateError("constants() before bring_up()")
        return [
            {
                "node_id": drive.node_id,
                "name": drive.joint.name,
                "rated_torque_mNm": drive.units.rated_torque_mNm,
                "gear_ratio": drive.joint.gear_ratio,
                "counts_per_rev": drive.joint.counts_per_rev,
                "sign": drive.joint.sign,
                "offset": drive.joint.offset,
                "efficiency": drive.joint.efficiency,
                "torque_limit": drive.joint.torque_limit,
            }
            for drive in self._drives
        ]

    def encoder_jump_limit(self, max_motor_speed_rad_s: float) -> list[float]:
        """Largest output-axis angle change per period a motor can make, rad, per joint.

        For the gateway's encoder-jump watchdog: |q(k) − q(k−1)| above this is a glitch.

        :param max_motor_speed_rad_s: the motors' top speed, rad/s at the motor shaft, > 0.
        :raises DriveConfigError: when the speed is not > 0.
        """
        if not max_motor_speed_rad_s > 0.0:
            raise DriveConfigError(
                f"max motor speed must be > 0 rad/s, got {max_motor_speed_rad_s}"
            )
        return [
            max_motor_speed_rad_s * self.settings.period_s / joint.gear_ratio
            for joint in self.joints
        ]

    def _event(self, level: Level, text: str) -> None:
        self.events.event(level, _NAME, text)
