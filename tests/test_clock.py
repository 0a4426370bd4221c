"""The two clocks and the real-time helpers."""

from __future__ import annotations

import os
import threading
import time

from psmc_hil.clock import POLL_GUARD_NS, RealTimeClock, SimulatedClock, sleep_plan
from psmc_hil.rtos import apply_realtime, fifo_for_threads, pin_cpu


class _Medium:
    def __init__(self) -> None:
        self.t = 0
        self.calls: list[int] = []

    def now_ns(self) -> int:
        return self.t

    def advance_to(self, t_ns: int) -> None:
        self.calls.append(t_ns)
        self.t = t_ns


def test_simulated_clock_advances_the_medium_and_never_goes_back() -> None:
    medium = _Medium()
    clock = SimulatedClock(medium)
    assert clock.sleep_until(1_000_000) == 1_000_000
    assert clock.sleep_until(500_000) == 1_000_000
    assert medium.calls == [1_000_000]
    assert clock.kind == "simulated"


def test_sleep_plan() -> None:
    assert sleep_plan(0, 1_000_000, 200_000) == 800_000
    assert sleep_plan(900_000, 1_000_000, 200_000) == 0
    assert sleep_plan(2_000_000, 1_000_000, 0) == 0


def test_realtime_clock_never_wakes_early() -> None:
    for spin in (True, False):
        clock = RealTimeClock(margin_ns=300_000, spin=spin)
        deadline = time.monotonic_ns() + 2_000_000
        assert clock.sleep_until(deadline) >= deadline
        assert clock.now_ns() >= deadline


def test_a_spinning_clock_polls_until_shortly_before_the_deadline() -> None:
    clock = RealTimeClock(margin_ns=10_000_000, spin=True)  # no OS sleep: it spins 2 ms
    polls: list[int] = []
    clock.while_spinning = lambda: polls.append(time.monotonic_ns())
    deadline = time.monotonic_ns() + 2_000_000
    assert clock.sleep_until(deadline) >= deadline
    assert len(polls) > 10  # over and over while it spun ...
    # ... and none started near the deadline (a poll's own time stamp may come later, if the
    # thread is held up between the clock's check and the call: at most that last one)
    assert sum(1 for t in polls if t >= deadline - POLL_GUARD_NS + 5_000) <= 1
    clock.while_spinning = None
    count = len(polls)
    clock.sleep_until(time.monotonic_ns() + 100_000)
    assert len(polls) == count


def test_realtime_helpers_report_instead_of_raising() -> None:
    ok, message = pin_cpu(10_000)
    assert not ok and "CPU affinity 10000" in message
    assert apply_realtime(None, False, None) == []
    allowed = os.sched_getaffinity(0)
    try:
        results = apply_realtime(None, False, 0)
    finally:  # the rest of the suite runs on every CPU (a real-time rig needs two)
        os.sched_setaffinity(0, allowed)
    assert len(results) == 1 and isinstance(results[0][1], str)


def test_other_threads_run_just_below_the_loop_or_it_says_why_not() -> None:
    ready, done = threading.Event(), threading.Event()

    def idle() -> None:
        ready.set()
        done.wait(10.0)

    worker = threading.Thread(target=idle, name="worker")
    worker.start()
    try:
        ready.wait(10.0)
        assert worker.native_id is not None
        before = os.sched_getscheduler(worker.native_id)
        ok, message, restore = fifo_for_threads({worker.native_id: "worker"}, 3)
        if ok:  # root or CAP_SYS_NICE, as here
            assert os.sched_getscheduler(worker.native_id) == os.SCHED_FIFO
            assert os.sched_getparam(worker.native_id).sched_priority == 3
            assert "worker" in message
        else:
            assert message.startswith("thread 'worker' not set to SCHED_FIFO 3")
        restore()
        assert os.sched_getscheduler(worker.native_id) == before
    finally:
        done.set()
        worker.join()
    ok, message, _ = fifo_for_threads({2**30: "gone"}, 3)  # no such thread
    assert not ok and "'gone'" in message


def test_timer_slack_is_set_and_restored() -> None:
    from psmc_hil.rtos import set_timer_slack

    previous = set_timer_slack(1)
    assert previous is not None and previous > 0
    assert set_timer_slack(previous) == 1
