"""The 1 kHz cycle: read → update → write, the only place that knows time.

One cycle of period T (DESIGN.md "How data flows"):

1. sleep to the absolute deadline t_k (overruns are counted and skipped, never caught up);
2. drain frames that arrived since the last cycle (heartbeats, EMCY, late TPDOs), then SYNC
   (when the gateway produces it);
3. read: feedback from every drive until the feedback deadline after the SYNC as sent, never
   past the next cycle's start, and what has already arrived behind it (the newest sample
   wins; which frames belong to which phase is the frame reader's business,
   ``psmc_hil.frame_reader``), then the drives' snapshot (``DriveGroup.read``);
4. update: :class:`~psmc_hil.cycle.PsmcCycle` (kinematics, differences, the law: eq. 29 with
   the allowable set of eq. 30/31, τ = Jᵀf), pure;
5. write: RPDOs sent (``DriveGroup.write_torques``); the cycle's state handed to the logger
   (which never blocks in real time).

The loop keeps the timing and the order of the watchdogs. Every check returns a
:class:`~psmc_hil.watchdogs.Trip` instead of raising; the first trip ends the loop and the
caller performs the safe stop.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import can

from drivers.cia402.drive import FeedbackSnapshot, Health, HealthStatus
from drivers.cia402.group import CommandResult
from psmc_hil.clock import Clock
from psmc_hil.cycle import PsmcCycle
from psmc_hil.frame_reader import FrameReader
from psmc_hil.log.records import CycleRecord
from psmc_hil.log.schemas import CycleFlag
from psmc_hil.timing import LoopTiming
from psmc_hil.watchdogs import Trip, Watchdogs

#: Frames read per drain, so that a babbling node cannot hold the loop.
_DRAIN_LIMIT = 64
# The cycle flags as plain ints: OR-ing IntFlag members runs enum.py's Python code each time.
_CLAMP_FIRED = int(CycleFlag.CLAMP_FIRED)
_DEADLINE_MISSED = int(CycleFlag.DEADLINE_MISSED)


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

    def begin_cycle(self) -> None: ...

    def on_frame(self, msg: can.Message, t_ns: int) -> Health | None: ...

    def read(self, t_ns: int) -> FeedbackSnapshot: ...

    def write_torques(self, tau: Sequence[float], t_ns: int) -> CommandResult: ...


@dataclass(frozen=True, slots=True)
class LoopSettings:
    """Cycle timing and the experiment's time axis.

    :param period_ns: T, ns.
    :param feedback_deadline_ns: how long after the SYNC (as sent, or the period's start with a
        kernel SYNC) the loop waits for TPDOs, ns; never past the next cycle's start.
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
    """read → update → write at period T, with watchdogs. Not thread-safe: one loop thread.

    :param settings: timing and the experiment's time axis.
    :param clock: the loop's clock (simulated in lockstep).
    :param bus: where SYNC goes (when the gateway produces it).
    :param frames: what the loop receives through (the gateway picks it for the clock).
    :param drives: the host side of the drives (read and write).
    :param cycle: the update step; its record is the one logged every cycle.
    :param watchdogs: the feedback, overrun (and, through ``cycle``, encoder and
        conditioning) watchdogs.
    :param logger: the logging tap.
    :param stop_requested: polled once per cycle (signals, the stop check).
    :param progress: called with the fraction done now and then.
    """

    def __init__(
        self,
        settings: LoopSettings,
        clock: Clock,
        bus: can.BusABC,
        frames: FrameReader,
        drives: Drives,
        cycle: PsmcCycle,
        watchdogs: Watchdogs,
        logger: Logger,
        stop_requested: Callable[[], bool],
        progress: Callable[[float], None] | None = None,
    ) -> None:
        self._s = settings
        self._clock = clock
        self._bus = bus
        self._frames = frames
        self._drives = drives
        self._cycle = cycle
        self._wd = watchdogs
        self._log = logger
        self._names = cycle.joint_names
        self._stop_requested = stop_requested
        self._progress = progress
        self.timing = LoopTiming()
        self._polled_trip: Trip | None = None

    # -- frames -------------------------------------------------------------------------------

    def _dispatch(self, msg: can.Message, t_ns: int) -> Trip | None:
        health = self._drives.on_frame(msg, t_ns)  # an error frame may end the run
        if health is None:
            return None
        return Trip(health.reason, t_ns, health.detail)

    def _drain(self, t_ns: int) -> Trip | None:
        frames = self._frames
        held = frames.take_held(t_ns)
        if held is not None:
            trip = self._dispatch(held, t_ns)
            if trip is not None:
                return trip
        if frames.blocked:
            return None
        return self._read_all(t_ns, False)

    def _read_all(self, t_ns: int, newer: bool) -> Trip | None:
        """Read and dispatch up to :data:`_DRAIN_LIMIT` frames without waiting: the phase's
        (``newer`` false; none past ``t_ns``), or those already arrived behind the complete
        feedback (``newer``, :meth:`_take_newer`)."""
        frames = self._frames
        for _ in range(_DRAIN_LIMIT):
            try:
                msg = frames.waiting() if newer else frames.recv(0.0, t_ns)
            except can.CanError as exc:
                return Trip("bus_error", t_ns, f"receive failed: {exc}")
            if msg is None:  # none, or (a drain) one that ends after the wake-up: held
                return None
            trip = self._dispatch(msg, t_ns)
            if trip is not None:
                return trip
        return None

    def poll_frames(self) -> None:
        """Between cycles (a real-time clock spinning to the next deadline): read and
        dispatch what has come in; a trip ends the loop before the next cycle."""
        if self._polled_trip is None:
            self._polled_trip = self._drain(self._clock.now_ns())

    def _collect(self, deadline_ns: int) -> Trip | None:
        clock = self._clock
        drives = self._drives
        frames = self._frames
        held = frames.take_held(deadline_ns)
        if held is not None:
            trip = self._dispatch(held, clock.now_ns())
            if trip is not None:
                return trip
        if frames.blocked:
            return None  # held past the deadline: the frames behind it end later still
        spin = self._s.spin_feedback
        while not drives.feedback_complete:
            now = clock.now_ns()
            remaining = deadline_ns - now
            if remaining <= 0:
                return None
            try:
                msg = frames.recv(0.0 if spin else remaining / 1e9, deadline_ns)
            except can.CanError as exc:
                return Trip("bus_error", now, f"receive failed: {exc}")
            if msg is None:  # none yet, or one past the deadline: the next drain's
                if spin and not frames.blocked:
                    continue
                return None
            trip = self._dispatch(msg, now)
            if trip is not None:
                return trip
        return self._take_newer(clock.now_ns())

    def _take_newer(self, t_ns: int) -> Trip | None:
        """With the feedback complete, read what has already arrived behind it, so that the
        newest sample of each drive is this cycle's: after a stall of the drives' side, their
        answers to earlier SYNCs arrive first, and the first of them would stand for this
        cycle (CI: an ``encoder_jump`` trip right after a 20.5 ms stall of the virtual rig)."""
        return self._read_all(t_ns, True)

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
        clock, wd, timing = self._clock, self._wd, self.timing
        period = s.period_ns
        t_start = s.t_start_ns
        # What came in during set-up (the drives' heartbeats since bring-up) is read now, so
        # that it does not hold up the first cycle's SYNC.
        trip = self._drain(clock.now_ns())
        if trip is not None:
            return LoopResult(0, trip, False, t_start, timing)
        now = clock.now_ns()
        if now >= t_start:  # set-up ran past the planned start: begin at the next boundary
            t_start = (now // period + 1) * period
        k = 0
        interrupted = False
        next_progress = 0
        while k < s.cycles:
            if self._stop_requested():
                interrupted = True
                break
            t_k = t_start + k * period
            wake = clock.sleep_until(t_k)
            trip = self._polled_trip  # read while the clock spun to t_k
            if trip is not None:
                break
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
            trip = self._one_cycle(k, t_k, wake)
            if trip is not None:
                break
            k += 1
            if self._progress is not None and k >= next_progress:
                self._progress(k / s.cycles)
                next_progress = k + 250
        leftover = self._frames.leftover()
        if leftover is not None:  # read (and logged) but its phase never came
            self._drives.on_frame(leftover[0], leftover[1])
        return LoopResult(k, trip, interrupted, t_start, timing)

    def _one_cycle(self, k: int, t_k: int, wake: int) -> Trip | None:
        """Cycle k woken at ``wake`` (less than a period late): read, update, write, log."""
        s, clock, drives, wd, timing = self._s, self._clock, self._drives, self._wd, self.timing
        trip = self._drain(wake)
        if trip is not None:
            return trip
        drives.begin_cycle()
        sync_ns = t_k  # a kernel SYNC goes out on the period's phase
        if s.produce_sync:
            sync_ns = clock.now_ns()
            trip = self._send(drives.sync_message, wake)
            if trip is not None:
                return trip
        # The feedback deadline counts from the SYNC as sent (a cycle that woke late waits as
        # long for its drives' answer), never past the next cycle's start.
        trip = self._collect(min(sync_ns + s.feedback_deadline_ns, t_k + s.period_ns))
        if trip is not None:
            return trip
        t_fb = clock.now_ns()
        timing.feedback.add(t_fb - t_k)
        feedback = drives.read(t_fb)
        trip = wd.feedback(feedback.fresh, self._names, t_fb)
        if trip is not None:
            return trip
        health = feedback.health
        if health.status is HealthStatus.STOP:
            return Trip(health.reason, t_fb, health.detail)
        cycle = self._cycle
        trip = cycle.update(k, feedback, health.status is HealthStatus.OK, t_fb)
        if trip is not None:
            return trip
        if cycle.law.reset_now:
            wd.reset_feedback()
        rec = cycle.record
        command = drives.write_torques(rec.tau, clock.now_ns())
        t_done = clock.now_ns()
        missed = t_done >= t_k + s.period_ns
        flags = rec.flags
        if command.clamped:
            flags |= _CLAMP_FIRED
        if missed:
            timing.missed_deadlines += 1
            flags |= _DEADLINE_MISSED
        timing.compute.add(t_done - t_fb)
        rec.torque_cmd_raw = command.torque_cmd_raw
        rec.lateness_ns = wake - t_k
        rec.compute_ns = t_done - t_fb
        rec.feedback_ns = t_fb - t_k
        rec.flags = flags
        self._log.state(rec, t_k + s.stamp_offset_ns)
        if self._log.failed:
            return Trip("log_failed", t_done, "the MCAP writer failed (disk full?)")
        return wd.overrun(missed, t_done)
