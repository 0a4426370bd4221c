"""The 1 kHz cycle: read → update → write, the only place that knows time.

One cycle of period T (DESIGN.md "How data flows"):

1. sleep to the absolute deadline t_k (overruns are counted and skipped, never caught up);
2. drain frames that arrived since the last cycle (heartbeats, EMCY, late TPDOs), then SYNC
   (when the gateway produces it);
3. feedback from every drive until a deadline inside the cycle (in lockstep a frame that ends
   after it is the next cycle's; one the drain reads that ends after the wake-up is this
   cycle's);
4. joint angles → forward kinematics, Jacobian; v by time difference of p (as in the paper);
5. the trajectory's p_d, v_d; PSMC (eq. 29 with the allowable set of eq. 30/31) → τ = Jᵀf;
6. RPDOs sent; the cycle's state handed to the logger (which never blocks in real time).

Every watchdog check returns a :class:`~psmc_hil.watchdogs.Trip` instead of raising; the first
trip ends the loop and the caller performs the safe stop.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import can

from drivers.cia402.drive import Health, HealthStatus
from psmc_hil.clock import Clock
from psmc_hil.control import Psmc, PsmcState
from psmc_hil.errors import KinematicsError, NonFiniteInputError, SingularPoseError
from psmc_hil.log.records import CycleRecord
from psmc_hil.log.schemas import CycleFlag
from psmc_hil.timing import LoopTiming
from psmc_hil.watchdogs import Trip, Watchdogs

#: SocketCAN error-frame class bit for bus-off (linux/can/error.h CAN_ERR_BUSOFF).
_CAN_ERR_BUSOFF = 0x40
#: Bit 4 of the CiA 402 statusword: the power stage has voltage.
_SW_VOLTAGE_ENABLED = 1 << 4
#: Error frames tolerated within one second before the bus counts as failing.
_ERROR_FRAMES_PER_S = 50
#: Frames read per drain, so that a babbling node cannot hold the loop.
_DRAIN_LIMIT = 64
# The cycle flags as plain ints: OR-ing IntFlag members runs enum.py's Python code each time.
_FEEDBACK_MISSING = int(CycleFlag.FEEDBACK_MISSING)
_SATURATED = int(CycleFlag.SATURATED)
_DRIVES_NOT_ENABLED = int(CycleFlag.DRIVES_NOT_ENABLED)
_CLAMP_FIRED = int(CycleFlag.CLAMP_FIRED)
_DEADLINE_MISSED = int(CycleFlag.DEADLINE_MISSED)


def _difference(x: tuple[float, ...], x_prev: tuple[float, ...], dt: float) -> tuple[float, ...]:
    """``(x − x_prev) / dt`` per axis: the backward difference of the paper (Sec. IV).

    :raises ValueError: the two have different lengths.
    """
    if len(x) == 2 and len(x_prev) == 2:  # the planar case, without a comprehension
        return (x[0] - x_prev[0]) / dt, (x[1] - x_prev[1]) / dt
    return tuple([(a - b) / dt for a, b in zip(x, x_prev, strict=True)])


class Kinematics(Protocol):
    """What the loop needs of ``psmc_hil.kinematics`` (FiveBar, Serial2Link)."""

    def forward_jacobian_and_singularity(
        self, q: Sequence[float]
    ) -> tuple[tuple[float, float], tuple[tuple[float, float], tuple[float, float]], float]: ...


class Trajectory(Protocol):
    """What the loop needs of a trajectory: p_d(t); v_d is the loop's backward difference."""

    def position(self, t: float) -> tuple[float, ...]: ...


class Logger(Protocol):
    """The logging tap (``psmc_hil.log.writer.McapLogger``)."""

    def state(self, rec: CycleRecord, t_ns: int) -> None: ...

    @property
    def failed(self) -> bool: ...


class Drives(Protocol):
    """The host side of the drives (``drivers.cia402.group.DriveGroup``)."""

    @property
    def sync_message(self) -> can.Message: ...

    @property
    def feedback_complete(self) -> bool: ...

    @property
    def q(self) -> list[float]: ...

    @property
    def fresh(self) -> list[bool]: ...

    @property
    def statusword(self) -> list[int]: ...

    @property
    def position_raw(self) -> list[int]: ...

    @property
    def torque_actual_raw(self) -> list[int]: ...

    @property
    def torque_cmd_raw(self) -> list[int]: ...

    @property
    def clamp_count(self) -> int: ...

    def begin_cycle(self) -> None: ...

    def on_frame(self, msg: can.Message, t_ns: int) -> None: ...

    def write_torques(self, tau: Sequence[float], t_ns: int) -> None: ...

    def health(self, t_ns: int) -> Health: ...


@dataclass(frozen=True, slots=True)
class LoopSettings:
    """Cycle timing and the experiment's time axis.

    :param period_ns: T, ns.
    :param feedback_deadline_ns: how long after SYNC the loop waits for TPDOs, ns.
    :param t0: experiment time of the first cycle, s (the trajectory's time axis).
    :param cycles: number of cycles to run.
    :param produce_sync: the gateway sends SYNC itself (``loop.sync: gateway``).
    :param t_start_ns: clock time of the first cycle (a period boundary), ns; if the clock is
        already past it when the loop starts, the next period boundary.
    :param stamp_offset_ns: added to clock time for log stamps (epoch offset in real time).
    :param spin_feedback: poll the bus without sleeping while waiting for feedback (real time
        with ``loop.spin``: no OS wake-up latency between a TPDO's arrival and its reading).
    """

    period_ns: int
    feedback_deadline_ns: int
    t0: float
    cycles: int
    produce_sync: bool
    t_start_ns: int
    stamp_offset_ns: int = 0
    spin_feedback: bool = False


@dataclass(slots=True)
class LoopResult:
    """How the loop ended."""

    cycles: int
    trip: Trip | None
    interrupted: bool
    t_start_ns: int
    timing: LoopTiming


class ControlLoop:
    """read → update → write at period T, with watchdogs. Not thread-safe: one loop thread."""

    def __init__(
        self,
        settings: LoopSettings,
        clock: Clock,
        bus: can.BusABC,
        drives: Drives,
        kinematics: Kinematics,
        trajectory: Trajectory,
        law: Psmc,
        watchdogs: Watchdogs,
        logger: Logger,
        joint_names: Sequence[str],
        record: CycleRecord,
        stop_requested: Callable[[], bool],
        progress: Callable[[float], None] | None = None,
    ) -> None:
        self._s = settings
        self._clock = clock
        self._bus = bus
        self._drives = drives
        self._kin = kinematics
        self._traj = trajectory
        self._law = law
        self._wd = watchdogs
        self._log = logger
        self._names = tuple(joint_names)
        self._rec = record
        self._stop_requested = stop_requested
        self._progress = progress
        self.timing = LoopTiming()
        self._error_frames: list[int] = []
        # Lockstep: reading a frame moves the clock to its end, so a receive can return a frame
        # that ends after the phase it is read in (the drain: after the wake-up; the feedback
        # wait: after the deadline). Such a frame is held, with its end, for the phase it
        # belongs to, as on a bus it would not have arrived yet. In real time a frame that a
        # receive returns has arrived; only the reader's wake-up may have been later.
        self._simulated = clock.kind == "simulated"
        self._held: can.Message | None = None
        self._held_ns = 0

    # -- frames -------------------------------------------------------------------------------

    def _dispatch(self, msg: can.Message, t_ns: int) -> Trip | None:
        self._drives.on_frame(msg, t_ns)  # the driver counts error frames too
        if msg.is_error_frame:
            return self._on_error_frame(msg, t_ns)
        return None

    def _on_error_frame(self, msg: can.Message, t_ns: int) -> Trip | None:
        if msg.arbitration_id & _CAN_ERR_BUSOFF:
            return Trip("bus_off", t_ns, "the CAN controller reports bus-off")
        window = self._error_frames
        window.append(t_ns)
        while window and window[0] < t_ns - 1_000_000_000:
            window.pop(0)
        if len(window) > _ERROR_FRAMES_PER_S:
            return Trip("bus_error", t_ns, f"{len(window)} error frames within 1 s")
        return None

    def _held_back(self, msg: can.Message, limit_ns: int) -> bool:
        """Lockstep: hold ``msg`` if reading it moved the clock past ``limit_ns``."""
        if not self._simulated:
            return False
        end = self._clock.now_ns()
        if end <= limit_ns:
            return False
        self._held = msg
        self._held_ns = end
        return True

    def _release(self, until_ns: int, t_ns: int) -> tuple[bool, Trip | None]:
        """Dispatch the held frame if it ends by ``until_ns``: ``(nothing held any more, trip)``."""
        held = self._held
        if held is None:
            return True, None
        if self._held_ns > until_ns:
            return False, None
        self._held = None
        return True, self._dispatch(held, t_ns)

    def _drain(self, t_ns: int) -> Trip | None:
        free, trip = self._release(t_ns, t_ns)
        if trip is not None or not free:
            return trip
        recv = self._bus.recv
        for _ in range(_DRAIN_LIMIT):
            try:
                msg = recv(0.0)
            except can.CanError as exc:
                return Trip("bus_error", t_ns, f"receive failed: {exc}")
            if msg is None:
                return None
            if self._held_back(msg, t_ns):  # it ends after the wake-up: for the feedback wait
                return None
            trip = self._dispatch(msg, t_ns)
            if trip is not None:
                return trip
        return None

    def _collect(self, deadline_ns: int) -> Trip | None:
        clock = self._clock
        drives = self._drives
        free, trip = self._release(deadline_ns, clock.now_ns())
        if trip is not None or not free:
            return trip  # held past the deadline: the frames behind it end later still
        recv = self._bus.recv
        spin = self._s.spin_feedback
        while not drives.feedback_complete:
            now = clock.now_ns()
            remaining = deadline_ns - now
            if remaining <= 0:
                return None
            try:
                msg = recv(0.0 if spin else remaining / 1e9)
            except can.CanError as exc:
                return Trip("bus_error", now, f"receive failed: {exc}")
            if msg is None:
                if spin:
                    continue
                return None
            if self._held_back(msg, deadline_ns):  # not this cycle's: the next drain reads it
                return None
            trip = self._dispatch(msg, now)
            if trip is not None:
                return trip
        return None

    def _send(self, msg: can.Message, t_ns: int) -> Trip | None:
        try:
            self._bus.send(msg)
        except can.CanError as exc:
            return Trip("bus_error", t_ns, f"send failed: {exc}")
        return None

    # -- the cycle ----------------------------------------------------------------------------

    def run(self) -> LoopResult:
        """Run the configured number of cycles or until a trip or a stop request."""
        s = self._s
        clock, drives, rec, wd, law = self._clock, self._drives, self._rec, self._wd, self._law
        period = s.period_ns
        T = period / 1e9
        names = self._names
        timing = self.timing
        state: PsmcState = law.reset()
        need_reset = True
        m = len(names)
        q_last = [0.0] * m  # each joint's last fresh angle
        k_last = [-1] * m  # ... and its cycle; -1: never reported
        gap = [1] * m
        check = [False] * m
        p_prev: tuple[float, ...] | None = None
        p_d_prev = self._traj.position(s.t0 - T)
        k_prev = k_prev_d = -1
        zero_tau = (0.0,) * len(names)
        t_start = s.t_start_ns
        now = clock.now_ns()
        if now >= t_start:  # set-up ran past the planned start: begin at the next boundary
            t_start = (now // period + 1) * period
        k = 0
        trip: Trip | None = None
        interrupted = False
        next_progress = 0
        while k < s.cycles:
            if self._stop_requested():
                interrupted = True
                break
            t_k = t_start + k * period
            wake = clock.sleep_until(t_k)
            late = wake - t_k
            if late >= period:
                skipped = late // period
                timing.missed_deadlines += skipped
                for _ in range(skipped):
                    trip = wd.overrun(True, wake)
                    if trip is not None:
                        break
                if trip is not None:
                    break
                k += skipped
                continue
            timing.lateness.add(late)
            trip = self._drain(wake)
            if trip is not None:
                break
            drives.begin_cycle()
            if s.produce_sync:
                trip = self._send(drives.sync_message, wake)
                if trip is not None:
                    break
            trip = self._collect(t_k + s.feedback_deadline_ns)
            if trip is not None:
                break
            t_fb = clock.now_ns()
            timing.feedback.add(t_fb - t_k)
            flags = 0
            trip = wd.feedback(drives.fresh, names, t_fb)
            if trip is not None:
                break
            if not drives.feedback_complete:
                flags |= _FEEDBACK_MISSING
            health = drives.health(t_fb)
            if health.status is HealthStatus.STOP:
                trip = Trip(health.reason, t_fb, health.detail)
                break
            enabled = health.status is HealthStatus.OK
            q = tuple(drives.q)
            fresh = drives.fresh
            for i in range(m):
                # A joint's step is checked against its previous fresh angle, if it had one.
                check[i] = fresh[i] and k_last[i] >= 0
                gap[i] = k - k_last[i]
            trip = wd.encoder(q, q_last, gap, check, names, t_fb)
            if trip is not None:
                break
            for i in range(m):
                if fresh[i]:
                    q_last[i] = q[i]
                    k_last[i] = k
            # Before every joint has reported once there is no measured pose to control.
            pose_known = min(k_last) >= 0
            p: tuple[float, ...]
            if pose_known:
                try:
                    p, J, conditioning = self._kin.forward_jacobian_and_singularity(q)
                except NonFiniteInputError as exc:
                    trip = Trip("non_finite", t_fb, str(exc))
                    break
                except SingularPoseError as exc:
                    trip = Trip("singular_pose", t_fb, str(exc))
                    break
                except KinematicsError as exc:
                    trip = Trip("workspace", t_fb, str(exc))
                    break
                trip = wd.singularity(conditioning, t_fb)
                if trip is not None:
                    break
            else:
                p = p_prev if p_prev is not None else (0.0,) * len(p_d_prev)
            # v and v_d by the time difference of p and p_d, as in the paper (Sec. IV); over the
            # real gap when cycles were skipped.
            if p_prev is not None and pose_known:
                v = _difference(p, p_prev, (k - k_prev) * T)
            else:
                v = (0.0,) * len(p)
            t_exp = s.t0 + k * T
            p_d = self._traj.position(t_exp)
            v_d = _difference(p_d, p_d_prev, (k - k_prev_d) * T)
            if enabled and pose_known:
                if need_reset:
                    state = law.reset()
                    need_reset = False
                    wd.reset_feedback()
                try:
                    out = law.step(state, p, v, p_d, v_d, J)
                except NonFiniteInputError as exc:
                    trip = Trip("non_finite", t_fb, str(exc))
                    break
                state = out.state
                tau = out.tau
                rec.f_star, rec.f, rec.kappa = out.f_star, out.f, out.kappa
                rec.tau_star, rec.tau = out.tau_star, tau
                if out.kappa < 1.0:
                    flags |= _SATURATED
            else:
                need_reset = True
                tau = zero_tau
                rec.f_star = rec.f = (0.0,) * len(p)
                rec.tau_star = rec.tau = zero_tau
                rec.kappa = 1.0
                flags |= _DRIVES_NOT_ENABLED
            for sw in drives.statusword:
                if not sw & _SW_VOLTAGE_ENABLED:
                    flags |= _DRIVES_NOT_ENABLED
            clamps = drives.clamp_count
            drives.write_torques(tau, clock.now_ns())
            if drives.clamp_count != clamps:
                flags |= _CLAMP_FIRED
            t_done = clock.now_ns()
            missed = t_done >= t_k + period
            if missed:
                timing.missed_deadlines += 1
                flags |= _DEADLINE_MISSED
            timing.compute.add(t_done - t_fb)
            rec.cycle = k
            rec.t = t_exp
            rec.q = q
            rec.p, rec.v, rec.p_d, rec.v_d = p, v, p_d, v_d
            rec.a, rec.da = state.a, state.da
            rec.statusword = drives.statusword
            rec.position_raw = drives.position_raw
            rec.torque_actual_raw = drives.torque_actual_raw
            rec.torque_cmd_raw = drives.torque_cmd_raw
            rec.lateness_ns = late
            rec.compute_ns = t_done - t_fb
            rec.feedback_ns = t_fb - t_k
            rec.flags = flags
            self._log.state(rec, t_k + s.stamp_offset_ns)
            if self._log.failed:
                trip = Trip("log_failed", t_done, "the MCAP writer failed (disk full?)")
                break
            if pose_known:
                p_prev = p
                k_prev = k
            p_d_prev = p_d
            k_prev_d = k
            trip = wd.overrun(missed, t_done)
            if trip is not None:
                break
            k += 1
            if self._progress is not None and k >= next_progress:
                self._progress(k / s.cycles)
                next_progress = k + 250
        if self._held is not None:  # read (and logged) but its phase never came
            drives.on_frame(self._held, self._held_ns)
            self._held = None
        return LoopResult(k, trip, interrupted, t_start, timing)
