"""The loop itself (psmc_hil.loop.ControlLoop) on the lockstep virtual bus with simulated
drives: timing stamps, watchdog order, stop requests and the log's failure as a trip."""

from __future__ import annotations

from collections.abc import Callable

import can
from test_driver_bringup import PERIOD_NS, SimRig, make_rig

from cia402.objects import COB_TPDO1
from drivers.cia402.codec import decode_tpdo1
from psmc_hil.clock import SimulatedClock, SimulatedMedium
from psmc_hil.control import JointTorqueBox, Psmc, PsmcParams
from psmc_hil.cycle import PsmcCycle
from psmc_hil.frame_reader import FrameReader, LockstepFrames
from psmc_hil.kinematics import Serial2Link
from psmc_hil.log.records import CycleRecord
from psmc_hil.log.schemas import CycleFlag
from psmc_hil.loop import ControlLoop, LoopResult, LoopSettings
from psmc_hil.watchdogs import WatchdogLimits, Watchdogs
from virtual_bus.drive_faults import Silent
from virtual_bus.faults import error_frame


class Hold:
    def position(self, t: float) -> tuple[float, float]:
        return (0.3, 0.5)


class Collect:
    """The logger: what each logged cycle carried."""

    def __init__(self, fail_after: int | None = None) -> None:
        self.rows: list[tuple[int, int, int, tuple[int, ...]]] = []
        self.positions: list[tuple[int, ...]] = []  #: the raw encoder counts each cycle used
        self.fail_after = fail_after

    def state(self, rec: CycleRecord, t_ns: int) -> None:
        self.rows.append((rec.cycle, t_ns, rec.flags, tuple(rec.torque_cmd_raw)))
        self.positions.append(tuple(rec.position_raw))

    @property
    def failed(self) -> bool:
        return self.fail_after is not None and len(self.rows) >= self.fail_after


class LateWake:
    """The simulated clock, waking late at the given deadlines (a real-time loop that the
    machine held), once each."""

    kind = "simulated"

    def __init__(self, medium: SimulatedMedium, late_ns: dict[int, int]) -> None:
        self._clock = SimulatedClock(medium)
        self.late_ns = late_ns

    def now_ns(self) -> int:
        return self._clock.now_ns()

    def sleep_until(self, deadline_ns: int) -> int:
        return self._clock.sleep_until(deadline_ns + self.late_ns.pop(deadline_ns, 0))


def run(
    rig: SimRig, cycles: int, logger: Collect, stop: Callable[[], bool] = lambda: False,
    built: list[ControlLoop] | None = None, late: dict[int, int] | None = None,
    frames: Callable[[LockstepFrames], FrameReader] = lambda frames: frames,
) -> LoopResult:
    """``late``: cycle index → how late that cycle wakes, ns; ``frames``: what the loop reads
    the lockstep reader through."""
    watchdogs = Watchdogs(WatchdogLimits(3, (0.5, 0.5), 5, 0.0))
    law = Psmc(PsmcParams(K=800.0, B=4.0, L=0.05, H=0.04, T=1e-3), JointTorqueBox([5.0] * 2), 2)
    cycle = PsmcCycle(
        law, Serial2Link(0.5, 0.5), Hold(), watchdogs, ("j0", "j1"), CycleRecord(2, 2), 0.0, 1e-3
    )
    t_start = (rig.medium.now_ns() // PERIOD_NS + 2) * PERIOD_NS
    clock = LateWake(
        rig.medium, {t_start + k * PERIOD_NS: ns for k, ns in (late or {}).items()}
    )
    settings = LoopSettings(PERIOD_NS, 700_000, 0.0, cycles, True, t_start)
    loop = ControlLoop(
        settings, clock, rig.bus, frames(LockstepFrames(rig.bus, clock)), rig.group, cycle,
        watchdogs, logger, stop,
    )
    if built is not None:
        built.append(loop)
    return loop.run()


def started(**kwargs: object) -> SimRig:
    rig = make_rig(**kwargs)
    rig.plant.q = [0.3, 1.2]  # a pose away from the serial arm's singularity
    rig.group.bring_up()
    rig.start_scenario()
    return rig


def test_every_cycle_is_logged_at_its_deadline_with_the_command_sent() -> None:
    rig = started()
    try:
        logger = Collect()
        result = run(rig, 20, logger)
        assert (result.cycles, result.trip, result.interrupted) == (20, None, False)
        assert [row[0] for row in logger.rows] == list(range(20))
        assert [row[1] for row in logger.rows] == [
            result.t_start_ns + k * PERIOD_NS for k in range(20)
        ]
        for _cycle, _t, flags, _cmd in logger.rows:
            assert not flags & (CycleFlag.FEEDBACK_MISSING | CycleFlag.DRIVES_NOT_ENABLED)
        assert logger.rows[-1][3] == tuple(rig.group.torque_cmd_raw) != (0, 0)
    finally:
        rig.close()


def test_a_silent_drive_trips_the_feedback_watchdog_after_its_cycles() -> None:
    rig = started(faults=[Silent(0.010, 1000.0, joint=1)])
    try:
        logger = Collect()
        result = run(rig, 100, logger)
        assert result.trip is not None
        assert result.trip.name == "feedback_missing"
        assert result.trip.detail == "joint j1: no feedback for 3 cycles"
        missing = [row for row in logger.rows if row[2] & CycleFlag.FEEDBACK_MISSING]
        assert len(missing) == 2  # the third cycle without feedback trips before it is logged
    finally:
        rig.close()


def test_a_cycle_that_woke_late_waits_the_feedback_deadline_after_its_sync() -> None:
    """Measured in real time: a cycle woken 354 µs late sent its SYNC then and waited for
    feedback only until 550 µs after its planned start, less than the bus needs (~290 µs), so
    it had none, however healthy the drives; three such cycles in a row stopped a run. The
    deadline is ``loop.feedback_deadline`` after the SYNC as sent (docs/configuration.md),
    never past the next cycle's start."""
    rig = started()
    try:
        logger = Collect()
        # the feedback deadline is 700 µs; late 500 µs: feedback ~790 µs after the planned start
        result = run(rig, 10, logger, late={4: 500_000, 7: 990_000})
        assert result.trip is None
        flags = {row[0]: row[2] for row in logger.rows}
        assert not flags[4] & CycleFlag.FEEDBACK_MISSING
        assert flags[7] & CycleFlag.FEEDBACK_MISSING  # 10 µs before the next cycle: none
        assert [row[1] for row in logger.rows] == [  # and no cycle started late for it
            result.t_start_ns + k * PERIOD_NS for k in range(10)
        ]
    finally:
        rig.close()


def _tpdo1(msg: can.Message | None) -> bool:
    return msg is not None and COB_TPDO1 < msg.arbitration_id <= COB_TPDO1 + 0x7F


class Burst:
    """The lockstep frames, with one burst as after a stall of the drives' side: at the
    ``at``-th cycle's feedback the drives' answers to the SYNC ``behind`` cycles before come
    first (replayed), and the cycle's own have already arrived behind them."""

    def __init__(self, inner: LockstepFrames, at: int, behind: int) -> None:
        self.inner, self.at, self.behind = inner, at, behind
        self.answers: list[list[can.Message]] = []  # each cycle's TPDO1 pair, in order
        self.queue: list[can.Message] = []
        self.own: list[can.Message] = []

    @property
    def blocked(self) -> bool:
        return not self.queue and self.inner.blocked

    def take_held(self, limit_ns: int) -> can.Message | None:
        return self.inner.take_held(limit_ns)

    def recv(self, timeout_s: float, limit_ns: int) -> can.Message | None:
        if self.queue:
            return self.queue.pop(0)
        msg = self.inner.recv(timeout_s, limit_ns)
        if not _tpdo1(msg):
            return msg
        assert msg is not None
        if not self.answers or len(self.answers[-1]) == 2:
            self.answers.append([])
        self.answers[-1].append(msg)
        if len(self.answers) - 1 == self.at and len(self.answers[-1]) == 1:
            while len(self.answers[-1]) < 2:  # the pair has arrived: read its second half
                other = self.inner.recv(timeout_s, limit_ns)
                assert other is not None
                if _tpdo1(other):
                    self.answers[-1].append(other)
            self.own = list(self.answers[-1])
            stale = self.answers[-1 - self.behind]
            self.queue = [stale[1], *self.own]
            return stale[0]
        return msg

    def waiting(self) -> can.Message | None:
        return self.queue.pop(0) if self.queue else None

    def leftover(self) -> tuple[can.Message, int] | None:
        return self.inner.leftover()


def test_the_newest_sample_that_has_arrived_is_the_cycles() -> None:
    """After a stall of the drives' side their answers to earlier SYNCs arrive first (the
    virtual rig's broker replays them; a CAN adapter can deliver a held-up batch): the first
    would stand for this cycle, and the step to the next would look like one period's motion
    (CI: ``encoder_jump`` right after a 20.5 ms stall). What has arrived behind the complete
    feedback is read too: the newest sample wins."""
    rig = started()
    try:
        logger = Collect()
        bursts: list[Burst] = []

        def burst(frames: LockstepFrames) -> FrameReader:
            bursts.append(Burst(frames, 50, 5))  # a 5 ms stall, once the arm moves
            return bursts[0]

        result = run(rig, 54, logger, frames=burst)
        assert result.trip is None
        own = [decode_tpdo1(m.data)[1] for m in bursts[0].own]
        stale = [decode_tpdo1(m.data)[1] for m in bursts[0].answers[45]]
        assert own != stale  # the stale sample is another
        assert list(logger.positions[50]) == own
    finally:
        rig.close()


def test_a_stop_request_ends_the_loop_between_cycles() -> None:
    rig = started()
    try:
        logger = Collect()
        result = run(rig, 100, logger, stop=lambda: len(logger.rows) >= 5)
        assert (result.cycles, result.trip, result.interrupted) == (5, None, True)
    finally:
        rig.close()


def test_a_failed_log_is_a_trip() -> None:
    rig = started()
    try:
        result = run(rig, 100, Collect(fail_after=3))
        assert result.trip is not None
        assert (result.trip.name, result.cycles) == ("log_failed", 2)
    finally:
        rig.close()


def test_what_came_in_during_set_up_is_read_before_the_first_cycle() -> None:
    """Frames that arrived before the loop (the drives' heartbeats since bring-up) are read
    and dispatched before the first cycle, so they do not hold up its SYNC."""
    rig = started()
    try:
        rig.medium.advance_to(rig.medium.now_ns() + 120_000_000)  # heartbeats, unread
        seen: list[int] = []

        def first_poll() -> bool:
            seen.append(rig.group.counters["heartbeats"])
            return False

        result = run(rig, 3, Collect(), first_poll)
        assert result.trip is None
        assert seen[0] >= 4  # two drives, 50 ms heartbeats: read before cycle 0
    finally:
        rig.close()


def test_a_trip_found_while_the_clock_spun_ends_the_loop_before_the_next_cycle() -> None:
    """``poll_frames`` (called by a spinning real-time clock) dispatches what came in; a
    frame that ends the run (bus-off) ends it before the next cycle."""
    rig = started()
    try:
        logger = Collect()
        polled: list[int] = []

        def poll_once() -> bool:  # stands in for the clock: one poll before the first cycle
            if not polled:
                rig.medium.deliver_error(error_frame("bus_off"), rig.medium.now_ns())
                polled.append(rig.group.counters["error_frames"])
                loop_ref[0].poll_frames()
                polled.append(rig.group.counters["error_frames"])
            return False

        loop_ref: list[ControlLoop] = []
        result = run(rig, 5, logger, poll_once, loop_ref)
        assert polled == [0, 1]
        assert result.trip is not None and result.trip.name == "bus_off"
        assert (result.cycles, logger.rows) == (0, [])
    finally:
        rig.close()
