"""Per-node cyclic state of one CiA 402 drive: feedback, faults, recovery, the next RPDO1.

Everything here is RT-safe: no ``canopen`` objects, no allocation per cycle
except the ints and floats Python makes anyway, events only on state changes.

Fault handling (issue 4): a statusword fault bit or an EMCY zeroes the torque at
once. Then, by ``DriveSettings.on_fault``, either a safe stop, or a fault reset
by a rising edge of controlword bit 7 (0x0000, then 0x0080 in the next cycle),
followed by the enable sequence 0x06 → 0x07 → 0x0F, one step per cycle as the
statusword confirms. Each step is bounded by ``step_timeout_s``; a failed
attempt starts the next one, up to ``reset_retries`` per fault episode, then a
safe stop. Heartbeat loss, an NMT state other than operational, and leaving
'operation enabled' without a fault are safe stops in either setting.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum
from typing import Final

from cia402 import objects
from cia402.objects import Command, NmtState, State, StatusBit, decode_state
from drivers.cia402 import codec
from drivers.cia402.emcy import decode_emcy
from drivers.cia402.settings import DriveSettings, JointConfig
from drivers.cia402.units import JointUnits
from drivers.errors import FrameError
from drivers.events import EventSink, Level

_NS_PER_S: Final = 1_000_000_000
_INT16_LIMIT: Final = (1 << 15) - 1
_FAULT_BIT: Final = int(StatusBit.FAULT)
_VOLTAGE_BIT: Final = int(StatusBit.VOLTAGE_ENABLED)


class HealthStatus(IntEnum):
    """What the gateway should do: carry on, hold while a drive recovers, or stop safely."""

    OK = 0
    RECOVERING = 1
    STOP = 2


class Reason:
    """Stable names of why the drives are not OK (a watchdog name for the gateway's trip line)."""

    DRIVE_FAULT: Final = "drive_fault"  #: fault bit or EMCY, with ``on_fault="safe_stop"``
    FAULT_RESET: Final = "drive_fault_reset"  #: RECOVERING: fault reset and re-enable under way
    RESET_FAILED: Final = "drive_fault_reset_failed"  #: the fault resets ran out
    HEARTBEAT_LOSS: Final = "heartbeat_loss"  #: no heartbeat within ``heartbeat_timeout_s``
    NMT_STATE: Final = "nmt_state"  #: a heartbeat reports a state other than operational
    LEFT_ENABLED: Final = "drive_disabled"  #: left 'operation enabled' without a fault
    BUS_ERROR: Final = "bus_error"  #: an RPDO1 could not be sent, or error frames piled up
    BUS_OFF: Final = "bus_off"  #: the CAN controller reports bus-off (an error frame)
    REQUESTED: Final = "safe_stop"  #: :meth:`DriveGroup.safe_stop` was called


@dataclass(frozen=True, slots=True)
class Health:
    """The drives' verdict for this cycle.

    :param status: OK, RECOVERING or STOP.
    :param reason: a stable name from :class:`Reason` (empty when OK).
    :param node: the node concerned (None when OK or not one node's doing).
    :param detail: one line for a human, e.g. ``node 2: no heartbeat for 0.151 s (timeout 0.15 s)``.
    """

    status: HealthStatus
    reason: str
    node: int | None
    detail: str = ""


HEALTH_OK: Final = Health(HealthStatus.OK, "", None)

COUNTER_NAMES: Final = (
    "tpdo1",
    "tpdo2",
    "heartbeats",
    "emcy",
    "bad_length",
    "unknown_id",
    "error_frames",
    "clamps",
    "non_finite",
    "faults",
    "resets",
    "send_errors",
)


class Counters:
    """Event counters of one bus, O(1) memory. Names: :data:`COUNTER_NAMES`."""

    __slots__ = COUNTER_NAMES

    def __init__(self) -> None:
        self.tpdo1 = 0  #: TPDO1 frames decoded
        self.tpdo2 = 0  #: TPDO2 frames decoded
        self.heartbeats = 0  #: heartbeats received
        self.emcy = 0  #: EMCY frames received (error resets included)
        self.bad_length = 0  #: frames of a known id with an unexpected length, ignored
        self.unknown_id = 0  #: frames no drive owns (or remote / extended frames), ignored
        self.error_frames = 0  #: CAN error frames
        self.clamps = 0  #: cycles in which the final torque clamp fired, per joint
        self.non_finite = 0  #: non-finite torque commands replaced by 0
        self.faults = 0  #: fault episodes (statusword fault bit or EMCY)
        self.resets = 0  #: fault-reset attempts
        self.send_errors = 0  #: RPDO1 frames the bus refused

    def as_dict(self) -> dict[str, int]:
        """A snapshot, keys in :data:`COUNTER_NAMES` order."""
        return {name: getattr(self, name) for name in COUNTER_NAMES}


class Feedback:
    """The latest feedback of every drive on one bus, and the last command sent, as lists
    indexed by joint.

    The lists are updated in place and never replaced; copy them to keep a cycle's values.
    """

    __slots__ = (
        "controlword",
        "fresh",
        "fresh_count",
        "position_raw",
        "q",
        "statusword",
        "torque_actual",
        "torque_actual_raw",
        "torque_cmd_raw",
        "velocity_raw",
    )

    def __init__(self, n: int) -> None:
        self.q: list[float] = [0.0] * n  #: joint angles at the output axis, rad
        self.statusword: list[int] = [0] * n  #: 0x6041
        self.position_raw: list[int] = [0] * n  #: 0x6064, increments
        self.torque_actual_raw: list[int] = [0] * n  #: 0x6077, ‰ of rated torque
        self.torque_actual: list[float] = [0.0] * n  #: 0x6077 at the output axis, N·m
        self.velocity_raw: list[int] = [0] * n  #: 0x606C, increments/s (TPDO2 only)
        self.torque_cmd_raw: list[int] = [0] * n  #: 0x6071 last sent by RPDO1, ‰
        self.controlword: list[int] = [0] * n  #: 0x6040 last sent by RPDO1
        self.fresh: list[bool] = [False] * n  #: TPDO1 received this cycle
        self.fresh_count = 0  #: how many entries of ``fresh`` are True

    def begin_cycle(self) -> None:
        """Mark every drive's feedback as not yet received this cycle. RT-safe."""
        fresh = self.fresh
        for i in range(len(fresh)):
            fresh[i] = False
        self.fresh_count = 0


class FeedbackSnapshot:
    """One cycle's feedback of every drive on one bus, as :meth:`DriveGroup.read` returns it.

    The group refills one object every cycle. ``q`` is a copy; the other lists are the
    group's live lists (valid until the next frame is dispatched: copy them to keep them).

    :ivar q: joint angles at the output axes, rad.
    :ivar fresh: whether each drive's TPDO1 arrived this cycle.
    :ivar complete: every drive's TPDO1 arrived this cycle.
    :ivar statusword: 0x6041 per drive.
    :ivar position_raw: 0x6064 per drive, increments.
    :ivar torque_actual_raw: 0x6077 per drive, ‰ of rated torque.
    :ivar voltage: every drive's power stage has voltage (statusword bit 4).
    :ivar health: the group's verdict for this cycle.
    """

    __slots__ = (
        "complete",
        "fresh",
        "health",
        "position_raw",
        "q",
        "statusword",
        "torque_actual_raw",
        "voltage",
    )

    def __init__(self, feedback: Feedback) -> None:
        self.q: tuple[float, ...] = tuple(feedback.q)
        self.fresh: list[bool] = feedback.fresh
        self.complete = False
        self.statusword: list[int] = feedback.statusword
        self.position_raw: list[int] = feedback.position_raw
        self.torque_actual_raw: list[int] = feedback.torque_actual_raw
        self.voltage = False
        self.health: Health = HEALTH_OK

    def refill(self, feedback: Feedback, health: Health) -> None:
        """Take this cycle's values from ``feedback``. RT-safe."""
        self.q = tuple(feedback.q)
        self.complete = feedback.fresh_count == len(feedback.fresh)
        voltage = True
        for statusword in feedback.statusword:
            if not statusword & _VOLTAGE_BIT:
                voltage = False
        self.voltage = voltage
        self.health = health


class Phase(IntEnum):
    """Where the host's handling of one drive is."""

    OPERATING = 0  #: operation enabled, torque commanded
    RESET_LOW = 1  #: send controlword 0x0000 (bit 7 low before the edge)
    RESET_EDGE = 2  #: send 0x0080: the rising edge of bit 7
    AWAIT_RESET = 3  #: hold 0x0080 until the fault bit clears
    ENABLING = 4  #: 0x06 → 0x07 → 0x0F as the statusword confirms
    STOPPED = 5  #: safe stop: zero torque, quick stop


#: Enable-sequence command for each state the drive may be in after a fault reset.
_ENABLE_COMMAND: Final = {
    State.NOT_READY_TO_SWITCH_ON: Command.SHUTDOWN,
    State.SWITCH_ON_DISABLED: Command.SHUTDOWN,
    State.READY_TO_SWITCH_ON: Command.SWITCH_ON,
    State.SWITCHED_ON: Command.ENABLE_OPERATION,
    State.OPERATION_ENABLED: Command.ENABLE_OPERATION,
}


class Cia402Drive:
    """The host's view of one drive during the cyclic phase.

    :param index: the joint's position in the group's lists.
    :param joint: the joint's configuration.
    :param units: its unit conversions (rated torque from bring-up).
    :param settings: fault policy and timeouts.
    :param feedback: the group's feedback lists (this drive writes entry ``index``).
    :param counters: the group's counters.
    :param events: where state changes are reported.
    :param on_stop: called once with the STOP health when this drive stops.
    """

    def __init__(
        self,
        index: int,
        joint: JointConfig,
        units: JointUnits,
        settings: DriveSettings,
        feedback: Feedback,
        counters: Counters,
        events: EventSink,
        on_stop: Callable[[Health], None],
    ) -> None:
        self.index = index
        self.joint = joint
        self.node_id = joint.node_id
        self.units = units
        self.settings = settings
        self.feedback = feedback
        self.counters = counters
        self.events = events
        self.name = f"cia402.node{joint.node_id}"
        self._on_stop = on_stop
        self.rpdo1_cob = objects.COB_RPDO1 + joint.node_id
        self.rpdo1_data = bytearray(codec.RPDO1_LENGTH)
        self._torque_limit = joint.torque_limit
        #: the limit in whole ‰: rounding a command to ‰ never goes past the limit (eq. 30)
        self._max_permille = min(units.max_torque_permille(joint.torque_limit), _INT16_LIMIT)
        self._step_timeout_ns = round(settings.step_timeout_s * _NS_PER_S)
        self._heartbeat_timeout_ns = round(settings.heartbeat_timeout_s * _NS_PER_S)
        self.phase = Phase.OPERATING
        self.health_now: Health = HEALTH_OK
        self._seen_statusword = False
        self._last_statusword = 0
        self._last_heartbeat_ns: int | None = None
        self._watch_since_ns: int | None = None
        self._retries_left = 0
        self._attempt = 0
        self._step_since_ns = 0
        self._last_command = -1
        self._fault_cause = ""
        self._clamping = False
        self._non_finite = False

    # --- receive ------------------------------------------------------------------
    def on_tpdo1(self, data: bytes | bytearray, t_ns: int) -> None:
        """Take one TPDO1: feedback, then fault and state checks. RT-safe."""
        try:
            statusword, position, torque = codec.decode_tpdo1(data)
        except FrameError:
            self.counters.bad_length += 1
            return
        self.counters.tpdo1 += 1
        fb = self.feedback
        i = self.index
        units = self.units
        fb.statusword[i] = statusword
        fb.position_raw[i] = position
        fb.torque_actual_raw[i] = torque
        fb.q[i] = units.angle(position)
        fb.torque_actual[i] = units.torque(torque)
        if not fb.fresh[i]:
            fb.fresh[i] = True
            fb.fresh_count += 1
        changed = statusword ^ self._last_statusword
        self._last_statusword = statusword
        first = not self._seen_statusword
        self._seen_statusword = True
        if first or changed:
            self._check_statusword(statusword, changed, first, t_ns)

    def _check_statusword(self, statusword: int, changed: int, first: bool, t_ns: int) -> None:
        state = decode_state(statusword)
        phase = self.phase
        if statusword & _FAULT_BIT:
            if phase is Phase.OPERATING:
                self._fault(f"statusword 0x{statusword:04X} ({state.label})", t_ns)
            elif phase is Phase.ENABLING:
                self._attempt_failed(f"fault again (statusword 0x{statusword:04X})", t_ns)
            return
        if phase is Phase.OPERATING:
            if state is not State.OPERATION_ENABLED:
                self._stop(
                    Reason.LEFT_ENABLED,
                    f"left 'operation enabled' (statusword 0x{statusword:04X}: {state.label})",
                )
            elif changed & _VOLTAGE_BIT and not first:
                if statusword & _VOLTAGE_BIT:
                    self._event(Level.INFO, "voltage enabled again (statusword bit 4)")
                else:
                    self._event(Level.WARN, "voltage lost (statusword bit 4 cleared): no torque")

    def on_tpdo2(self, data: bytes | bytearray, t_ns: int) -> None:
        """Take one TPDO2 (velocity actual). RT-safe."""
        try:
            velocity = codec.decode_tpdo2(data)
        except FrameError:
            self.counters.bad_length += 1
            return
        self.counters.tpdo2 += 1
        self.feedback.velocity_raw[self.index] = velocity

    def on_heartbeat(self, data: bytes | bytearray, t_ns: int) -> None:
        """Take one heartbeat; an NMT state other than operational stops. RT-safe."""
        if len(data) != 1:
            self.counters.bad_length += 1
            return
        self.counters.heartbeats += 1
        self._last_heartbeat_ns = t_ns
        state = data[0] & 0x7F
        if state != NmtState.OPERATIONAL and self.phase is not Phase.STOPPED:
            try:
                label = NmtState(state).name.lower().replace("_", "-")
            except ValueError:
                label = f"0x{state:02X}"
            self._stop(Reason.NMT_STATE, f"NMT state changed to {label} (heartbeat)")

    def on_emcy(self, data: bytes | bytearray, t_ns: int) -> None:
        """Take one EMCY: an event with the decoded code; a non-reset code is a fault. RT-safe."""
        try:
            emcy = decode_emcy(self.node_id, data)
        except FrameError:
            self.counters.bad_length += 1
            return
        self.counters.emcy += 1
        if emcy.is_reset:
            self._event(Level.INFO, emcy.describe())
            return
        self._event(Level.ERROR, emcy.describe())
        if self.phase is Phase.OPERATING:
            self._fault(emcy.describe(), t_ns)

    # --- faults -------------------------------------------------------------------
    def _fault(self, cause: str, t_ns: int) -> None:
        self.counters.faults += 1
        self._fault_cause = cause
        self._event(Level.ERROR, f"fault: {cause}; torque zeroed")
        if self.settings.on_fault == "safe_stop":
            self._stop(Reason.DRIVE_FAULT, f"fault: {cause}")
            return
        self._retries_left = self.settings.reset_retries
        self._attempt = 0
        self._begin_reset(t_ns)

    def _begin_reset(self, t_ns: int) -> None:
        if self._retries_left <= 0:
            self._stop(
                Reason.RESET_FAILED,
                f"fault: {self._fault_cause}; not cleared after {self._attempt} fault reset(s)",
            )
            return
        self._retries_left -= 1
        self._attempt += 1
        self.counters.resets += 1
        self.phase = Phase.RESET_LOW
        self._last_command = -1
        self.health_now = Health(
            HealthStatus.RECOVERING,
            Reason.FAULT_RESET,
            self.node_id,
            f"node {self.node_id}: fault reset {self._attempt} of "
            f"{self.settings.reset_retries} after {self._fault_cause}",
        )
        self._event(
            Level.INFO,
            f"fault reset attempt {self._attempt} of {self.settings.reset_retries}: "
            "controlword 0x0000",
        )

    def _attempt_failed(self, why: str, t_ns: int) -> None:
        self._event(Level.WARN, f"fault reset attempt {self._attempt} failed: {why}")
        self._begin_reset(t_ns)

    def _stop(self, reason: str, text: str) -> None:
        if self.phase is Phase.STOPPED:
            return
        self.phase = Phase.STOPPED
        self.health_now = Health(
            HealthStatus.STOP, reason, self.node_id, f"node {self.node_id}: {text}"
        )
        self._event(Level.ERROR, f"safe stop ({reason}): {text}")
        self._on_stop(self.health_now)

    def halt(self) -> None:
        """Stop commanding torque because the group stopped (another drive, or the gateway)."""
        self.phase = Phase.STOPPED

    # --- send ---------------------------------------------------------------------
    def next_controlword(self, t_ns: int) -> int:
        """The controlword this cycle needs, advancing the recovery sequence. RT-safe."""
        phase = self.phase
        if phase is Phase.OPERATING:
            return Command.ENABLE_OPERATION
        if phase is Phase.STOPPED:
            return Command.QUICK_STOP
        if phase is Phase.RESET_LOW:
            self.phase = Phase.RESET_EDGE
            return Command.DISABLE_VOLTAGE
        if phase is Phase.RESET_EDGE:
            self.phase = Phase.AWAIT_RESET
            self._step_since_ns = t_ns
            self._event(Level.INFO, "fault reset: controlword 0x0080 (rising edge of bit 7)")
            return Command.FAULT_RESET
        if t_ns - self._step_since_ns > self._step_timeout_ns:
            self._attempt_failed(
                f"no progress within {self.settings.step_timeout_s} s "
                f"(statusword 0x{self._last_statusword:04X})",
                t_ns,
            )
            if self.phase is Phase.RESET_LOW:
                self.phase = Phase.RESET_EDGE
                return Command.DISABLE_VOLTAGE
            return Command.DISABLE_OPERATION
        statusword = self._last_statusword
        if phase is Phase.AWAIT_RESET:
            if statusword & _FAULT_BIT:
                return Command.FAULT_RESET
            self.phase = Phase.ENABLING
        state = decode_state(statusword)
        command = _ENABLE_COMMAND.get(state, Command.DISABLE_VOLTAGE)
        if state is State.OPERATION_ENABLED:
            self.phase = Phase.OPERATING
            self.health_now = HEALTH_OK
            self._event(
                Level.INFO, f"re-enabled after fault reset {self._attempt}: operation enabled"
            )
            return command
        if command != self._last_command:
            self._last_command = command
            self._step_since_ns = t_ns
            self._event(Level.INFO, f"enable: controlword 0x{int(command):04X} ({state.label})")
        return command

    def torque_permille(self, torque: float) -> int:
        """This cycle's target torque, ‰: clamped at the joint limit, 0 unless enabled. RT-safe.

        The clamp at ±torque_limit (eq. 30's τ_max) is defence in depth: it must never
        fire when the control law is right, so each firing is counted and the start of
        each run of firings is an ERROR event.
        """
        if self.phase is not Phase.OPERATING or not self._seen_statusword:
            return 0
        if not math.isfinite(torque):
            self.counters.non_finite += 1
            if not self._non_finite:
                self._non_finite = True
                self._event(Level.ERROR, f"non-finite torque command {torque}: sending 0")
            return 0
        self._non_finite = False
        limit = self._torque_limit
        if torque > limit or torque < -limit:
            self.counters.clamps += 1
            if not self._clamping:
                self._clamping = True
                self._event(
                    Level.ERROR,
                    f"torque command {torque:.6g} N·m clamped to ±{limit:g} N·m (joint limit)",
                )
            torque = limit if torque > 0.0 else -limit
        else:
            self._clamping = False
        permille = self.units.permille(torque)
        # Quantisation, not a clamp: the nearest ‰ may lie just past the limit.
        if permille > self._max_permille:
            return self._max_permille
        if permille < -self._max_permille:
            return -self._max_permille
        return permille

    def encode(self, torque: float, t_ns: int) -> bytearray:
        """Encode this cycle's RPDO1 into :attr:`rpdo1_data` and return it. RT-safe."""
        controlword = self.next_controlword(t_ns)
        permille = self.torque_permille(torque)
        codec.encode_rpdo1(controlword, permille, self.rpdo1_data)
        self.feedback.controlword[self.index] = controlword
        self.feedback.torque_cmd_raw[self.index] = permille
        return self.rpdo1_data

    # --- health -------------------------------------------------------------------
    def health(self, t_ns: int) -> Health:
        """This drive's health now, checking heartbeat loss. RT-safe."""
        if self.phase is Phase.STOPPED:
            return self.health_now
        if self._watch_since_ns is None:
            self._watch_since_ns = t_ns
        last = self._last_heartbeat_ns
        since = self._watch_since_ns if last is None else last
        if t_ns - since > self._heartbeat_timeout_ns:
            self._stop(
                Reason.HEARTBEAT_LOSS,
                f"heartbeat lost: none for {(t_ns - since) / _NS_PER_S:.3f} s "
                f"(timeout {self.settings.heartbeat_timeout_s} s)",
            )
        return self.health_now

    def _event(self, level: Level, text: str) -> None:
        self.events.event(level, self.name, text)
