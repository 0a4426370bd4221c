"""What a real-time run says of its virtual rig falling behind real time: the events
(psmc_hil.rig_behind), and end to end, a broker stopped for 60 ms in a run."""

from __future__ import annotations

import contextlib
import io
import os
import signal
import threading
import time
from pathlib import Path

import can
import pytest

import psmc_hil.gateway as gateway
from psmc_hil.config import load_config
from psmc_hil.options import RunOptions
from psmc_hil.overrides import parse_assignments
from psmc_hil.replay.reader import read_log
from psmc_hil.rig_behind import SUMMARY_SOURCE, TRIP_SOURCE, RunSpan, behind_events
from psmc_hil.watchdogs import Trip

ROOT = Path(__file__).resolve().parent.parent
MS = 1_000_000
# The loop's first cycle at 10 s of the clock = t -1 s, its last ended 3 s later; 1 ms
# cycles; tie within 4 cycles.
RUN = RunSpan(
    t_start_ns=10_000 * MS, end_ns=13_000 * MS, t0=-1.0, period_ns=MS, trip_window_cycles=4
)


def test_a_rig_that_kept_up_says_nothing() -> None:
    assert behind_events([], RUN, None) == []
    before_the_loop = [(9_000 * MS, 5 * MS)]  # bring-up: not the run's
    after_it = [(13_001 * MS, 5 * MS)]  # the safe stop: not the run's either
    assert behind_events(before_the_loop + after_it, RUN, None) == []


def test_the_summary_counts_the_runs_stalls_and_names_the_longest() -> None:
    spans = [(9_999 * MS, 2 * MS), (11_500 * MS, 24 * MS), (12_000 * MS, 3 * MS)]
    ((source, text),) = behind_events(spans, RUN, None)
    assert source == SUMMARY_SOURCE
    assert "3 time(s)" in text
    assert "longest 24.0 ms at t=0.500 s" in text
    assert "29.0 ms in all" in text


def test_a_stop_during_or_just_after_a_stall_is_tied_to_it() -> None:
    spans = [(11_000 * MS, 2 * MS), (11_500 * MS, 24 * MS)]
    during = Trip("feedback_missing", 11_503 * MS, "joint left: no feedback for 3 cycles")
    events = behind_events(spans, RUN, during)
    assert [source for source, _ in events] == [SUMMARY_SOURCE, TRIP_SOURCE]
    assert ("the safe stop at t=0.503 s (feedback_missing) came as the virtual rig had fallen "
            "24.0 ms behind real time (from t=0.500 s)") in events[1][1]
    after = Trip("drive_fault", 11_527 * MS, "node 2: EMCY 0x8250")  # 3 ms after its end
    assert [s for s, _ in behind_events(spans, RUN, after)][-1] == TRIP_SOURCE


def test_a_loop_that_missed_its_own_cycles_meanwhile_was_stalled_with_the_rig() -> None:
    """A 39 ms stall of the whole machine (tools/freeze_tree.py): the loop woke 39 periods
    late and tripped ``overrun_streak``; the gateway did not go on without its rig."""
    spans = [(11_500 * MS, 39 * MS)]
    trip = Trip("overrun_streak", 11_539 * MS, "20 cycles in a row missed the SYNC")
    _, tied = behind_events(spans, RUN, trip)[1]
    assert tied.endswith("the machine stalled the gateway and the simulation together")


def test_a_rig_on_the_loops_cpu_does_not_blame_the_machine_alone() -> None:
    spans = [(11_500 * MS, 24 * MS)]
    trip = Trip("feedback_missing", 11_503 * MS, "")
    (_, summary), (_, tied) = behind_events(spans, RUN, trip, shared_cpu=True)
    assert "the gateway's threads on its CPU or the machine did not let them run" in summary
    assert tied.endswith("the simulation was not run (the gateway's threads on its CPU or the "
                         "machine)")
    assert "not the gateway" not in tied


def test_a_stop_long_after_a_stall_or_before_it_is_not_tied() -> None:
    spans = [(11_500 * MS, 24 * MS)]
    later = Trip("feedback_missing", 11_530 * MS, "")  # 6 cycles after its end
    earlier = Trip("feedback_missing", 11_499 * MS, "")
    for trip in (later, earlier):
        assert [s for s, _ in behind_events(spans, RUN, trip)] == [SUMMARY_SOURCE]


def test_a_broker_stopped_for_60_ms_is_named_as_the_cause_of_the_safe_stop(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The real rig, with its broker process stopped (SIGSTOP) for 60 ms after 300 cycles of
    the loop (SYNCs counted by a second client of the broker): the feedback watchdog stops the
    run, and the log says why. The watchdog waits 20 cycles here, so that the stalls of a
    loaded machine (the test suite's own) do not stop the run before the broker is held."""

    held_at: list[int] = []

    class StoppedRig(gateway.RealtimeRig):
        def start_broker(self) -> None:
            super().start_broker()
            pid, channel = self._broker.pid, self.socket

            def hold() -> None:
                with can.Bus(interface="virtual_bus", channel=channel) as watch:
                    syncs, deadline = 0, time.monotonic() + 30.0
                    while syncs < 300 and time.monotonic() < deadline:
                        msg = watch.recv(0.5)
                        syncs += msg is not None and msg.arbitration_id == 0x80
                    held_at.append(time.time_ns())
                    with contextlib.suppress(ProcessLookupError):  # the run ended before
                        os.kill(pid, signal.SIGSTOP)
                        time.sleep(0.06)
                        os.kill(pid, signal.SIGCONT)

            threading.Thread(target=hold, daemon=True).start()

    monkeypatch.setattr(gateway, "RealtimeRig", StoppedRig)
    config = load_config(ROOT / "configs" / "virtual-realtime.yaml", virtual=True)
    out = tmp_path / "rt.mcap"
    patient = config.with_overrides(
        duration=4.0, settings=parse_assignments(["watchdogs.feedback_missing_cycles=20"])
    )
    with contextlib.redirect_stdout(io.StringIO()):
        code = gateway.run_gateway(patient, RunOptions(virtual=True, realtime=True, out=out))
    assert code == 3
    log = read_log(out)
    stops = [t for t, _, source, _ in log.events if source.startswith("watchdog.")]
    if not held_at or stops[0] < held_at[0]:
        first = next(text for _, _, source, text in log.events if source.startswith("watchdog."))
        pytest.skip(f"a busy machine stopped the run before the broker was held: {first}")
    events = {source: text for _, _, source, text in log.events}
    assert SUMMARY_SOURCE in events
    assert TRIP_SOURCE in events, events.get("watchdog.feedback_missing")
    longest = float(events[SUMMARY_SOURCE].split("longest ")[1].split(" ms")[0])
    assert longest >= 55.0
