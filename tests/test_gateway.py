"""The gateway end to end on the lockstep virtual rig: the run, its log, every watchdog's safe stop.

Each watchdog is tripped on the real virtual rig (simulated drives and plant over the in-process
virtual bus). The safe stop must leave every simulated drive disabled, exit 3, log the trip as a
FATAL ``/events`` record naming the watchdog, and leave an MCAP file that an independent reader
(the ``mcap`` library) reads to the end.
"""

from __future__ import annotations

import math
import time
from datetime import datetime
from pathlib import Path
from typing import Any

import can
import pytest
from mcap.reader import make_reader

import psmc_hil.gateway as gateway
from cia402.objects import State
from psmc_hil.cli import main
from psmc_hil.log.schemas import CycleFlag
from psmc_hil.log.writer import McapLogger
from psmc_hil.replay.reader import read_log
from virtual_bus.port import Port

ROOT = Path(__file__).resolve().parent.parent
VIRTUAL = ROOT / "configs" / "virtual.yaml"


def write_config(tmp_path: Path, body: str, name: str = "run.yaml") -> Path:
    path = tmp_path / name
    path.write_text(f"base: {VIRTUAL}\n{body}", encoding="utf-8")
    return path


def scenario_event(event: str) -> str:
    """A scenario from t = −0.2 s with one event (YAML flow mapping)."""
    return f"scenario:\n  t0: -0.2\n  events:\n    - {event}\n"


class Captured:
    """The rig of the last lockstep run (to read the simulated drives' state afterwards)."""

    rig: Any = None


@pytest.fixture
def captured(monkeypatch: pytest.MonkeyPatch) -> Captured:
    box = Captured()
    build = gateway._lockstep_rig

    def capture(config: Any, start: tuple[float, float]) -> Any:
        made = build(config, start)
        box.rig = made.rig
        return made

    monkeypatch.setattr(gateway, "_lockstep_rig", capture)
    return box


def run(tmp_path: Path, body: str, duration: float = 1.5) -> tuple[int, Path]:
    config = write_config(tmp_path, body)
    out = tmp_path / "run.mcap"
    code = main(["run", "--config", str(config), "--virtual", "--duration", str(duration),
                 "--out", str(out)])
    return code, out


def fatal_events(path: Path) -> list[tuple[str, str]]:
    return [(name, msg) for _, level, name, msg in read_log(path).events if level == 50]


def assert_mcap_complete(path: Path) -> None:
    """The file has its summary and every message reads back through the mcap library."""
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        count = sum(1 for _ in reader.iter_messages())
    assert count == summary.statistics.message_count > 0


def assert_safe_stop(code: int, out: Path, captured: Captured, watchdog: str) -> None:
    assert code == 3
    events = fatal_events(out)
    assert any(name == f"watchdog.{watchdog}" for name, _ in events), events
    assert_mcap_complete(out)
    for drive in captured.rig.drives:
        assert drive.state is not State.OPERATION_ENABLED, drive.node_id


def test_virtual_run_completes_and_logs_every_topic(
    tmp_path: Path, captured: Captured, capsys: pytest.CaptureFixture[str]
) -> None:
    code, out = run(tmp_path, "", duration=1.2)
    assert code == 0
    assert_mcap_complete(out)
    log = read_log(out)
    states = log.states
    assert len(states["cycle"]) == 1200
    assert list(states["cycle"][:3]) == [0, 1, 2]
    assert math.isclose(float(states["t"][0]), -1.0)
    # Every frame both ways: SYNC out, TPDOs in, RPDOs out, SDO both ways at bring-up.
    tx_ids = set(int(i) for i in log.frames_tx["id"])
    rx_ids = set(int(i) for i in log.frames_rx["id"])
    assert {0x080, 0x201, 0x202, 0x601, 0x000} <= tx_ids
    assert {0x181, 0x182, 0x581, 0x701} <= rx_ids
    assert {"psmc_hil.config", "psmc_hil.drives", "psmc_hil.run"} <= set(log.metadata)
    assert log.metadata["psmc_hil.run"]["clock"] == "simulated"
    # Tracking during normal operation is accurate (the paper's setting D).
    err = states["p_d"] - states["p"]
    tail = err[200:]
    assert float(max(abs(tail.ravel()))) < 5e-3
    for drive in captured.rig.drives:
        assert drive.state is State.SWITCH_ON_DISABLED
    printed = capsys.readouterr().out
    assert "tracking (normal operation)" in printed and str(out) in printed
    assert "(lockstep: simulated bus times" in printed


def test_kernel_sync_runs_in_phase_with_the_cycles(tmp_path: Path) -> None:
    """loop.sync: kernel in lockstep: the SYNC task starts on a period boundary one period
    before the first cycle, so every cycle gets both TPDOs (it tripped feedback_missing after
    3 cycles when the task started wherever bring-up ended)."""
    code, out = run(tmp_path, "loop: {sync: kernel}\n", duration=1.0)
    assert code == 0
    flags = read_log(out).states["flags"]
    assert len(flags) == 1000
    assert not ((flags & CycleFlag.FEEDBACK_MISSING) != 0).any()


def test_two_lockstep_runs_log_identical_message_data(tmp_path: Path) -> None:
    body = (
        "scenario:\n  seed: 7\n  t0: -0.2\n  events:\n"
        "    - {kind: power_cut, start: 0.2, end: 0.4}\n"
        "    - {kind: jump, t: 0.6, offset: [0.02, 0.0]}\n"
    )
    logs, starts = [], []
    for name in ("a", "b"):
        config = write_config(tmp_path, body, f"{name}.yaml")
        out = tmp_path / f"{name}.mcap"
        before = time.time_ns()
        assert main(["run", "--config", str(config), "--virtual", "--duration", "1.2",
                     "--out", str(out)]) == 0
        with out.open("rb") as f:
            reader = make_reader(f)
            logs.append([(ch.topic, m.log_time, m.data) for _, ch, m in reader.iter_messages()])
            run = {m.name: m.metadata for m in reader.iter_metadata()}["psmc_hil.run"]
        # log_time = the real start (psmc_hil.run start_time) + the simulated time
        start = round(datetime.fromisoformat(run["start_time"]).timestamp() * 1e6) * 1000
        assert before - 1000 <= start <= time.time_ns()
        starts.append(start)
    assert len(logs[0]) > 6000
    # the message data are byte-identical; the log times differ by the start offset only
    assert [(t, d) for t, _, d in logs[0]] == [(t, d) for t, _, d in logs[1]]
    shift = starts[1] - starts[0]
    assert shift > 0
    assert all(b[1] - a[1] == shift for a, b in zip(logs[0], logs[1], strict=True))
    assert min(t for _, t, _ in logs[0]) >= starts[0]


def test_feedback_missing_trips(tmp_path: Path, captured: Captured) -> None:
    body = scenario_event("{kind: silent, start: 0.1, end: 0.5, joint: 1}")
    code, out = run(tmp_path, body)
    assert_safe_stop(code, out, captured, "feedback_missing")


def test_feedback_later_than_the_deadline_is_missing_feedback(
    tmp_path: Path, captured: Captured
) -> None:
    """A TPDO delayed past loop.feedback_deadline (0.55 ms; it ends about 0.69 ms after SYNC)
    counts as missing, in lockstep as in real time, though reading it moves the simulated
    clock to its end; the frame itself is still logged (the next cycle reads it)."""
    body = (
        "rig:\n  bus_faults:\n"
        "    - {kind: delay, ids: [0x182], delay: 0.0004, start: 0.5, end: 100.0}\n"
    )
    code, out = run(tmp_path, body)
    assert_safe_stop(code, out, captured, "feedback_missing")
    log = read_log(out)
    flags = log.states["flags"]
    missing = (flags & CycleFlag.FEEDBACK_MISSING) != 0
    assert missing[-2:].all() and int(missing.sum()) == 2  # the third one trips before its log
    assert len(flags) > 400
    late = log.frames_rx["id"] == 0x182
    assert int(late.sum()) >= len(flags) - 1  # every cycle's TPDO is logged, late or not


def test_encoder_jump_trips(tmp_path: Path, captured: Captured) -> None:
    body = scenario_event("{kind: encoder_glitch, start: 0.1, increments: 5000000, joint: 0}")
    code, out = run(tmp_path, body)
    assert_safe_stop(code, out, captured, "encoder_jump")


def test_drive_fault_and_emcy_trip(tmp_path: Path, captured: Captured) -> None:
    body = scenario_event("{kind: overtemperature, start: 0.1, end: 0.5, joint: 0}")
    code, out = run(tmp_path, body)
    assert_safe_stop(code, out, captured, "drive_fault")
    rx = read_log(out).frames_rx
    assert 0x81 in set(int(i) for i in rx["id"])  # the EMCY of node 1 is logged


def test_heartbeat_loss_trips(tmp_path: Path, captured: Captured) -> None:
    body = (
        "rig:\n  bus_faults:\n"
        "    - {kind: drop, ids: [0x702], probability: 1.0, start: 0.5, end: 100.0}\n"
    )
    code, out = run(tmp_path, body)
    assert_safe_stop(code, out, captured, "heartbeat_loss")


def test_bus_off_trips(tmp_path: Path, captured: Captured) -> None:
    body = "rig:\n  bus_faults:\n    - {kind: bus_off, start: 1.0, end: 1.1}\n"
    code, out = run(tmp_path, body)
    assert code == 3
    names = [name for name, _ in fatal_events(out)]
    assert "watchdog.bus_off" in names, names
    assert_mcap_complete(out)


def test_error_frames_trip_bus_error(tmp_path: Path, captured: Captured) -> None:
    # Every RPDO1 to node 1 is destroyed on the wire: the bus reports an error frame per cycle
    # (the drive's own command watchdog is off, so the bus watchdog is the one that acts).
    body = (
        "rig:\n  drives:\n    - {command_timeout: 0}\n  bus_faults:\n"
        "    - {kind: corrupt, ids: [0x201], probability: 1.0, start: 0.5, end: 100.0}\n"
    )
    code, out = run(tmp_path, body)
    assert_safe_stop(code, out, captured, "bus_error")
    assert read_log(out).frames_rx["is_error"].any()


def rogue_frame_at(
    monkeypatch: pytest.MonkeyPatch, captured: Captured, after_s: float, msg: can.Message
) -> None:
    """Another node on the rig's bus sends ``msg`` ``after_s`` into the run (e.g. a second
    master: a service tool left connected)."""
    build = gateway._lockstep_rig

    def with_rogue(config: Any, start: tuple[float, float]) -> Any:
        made = build(config, start)
        captured.rig = made.rig
        rogue = Port(made.medium, name="rogue")
        made.medium.schedule(made.medium.now_ns() + round(after_s * 1e9), lambda: rogue.send(msg))
        return made

    monkeypatch.setattr(gateway, "_lockstep_rig", with_rogue)


def test_nmt_state_change_trips(
    tmp_path: Path, captured: Captured, monkeypatch: pytest.MonkeyPatch
) -> None:
    # NMT enter pre-operational for node 2: its next heartbeat says so. (Its TPDOs stop too:
    # the feedback watchdog is relaxed here so that the NMT watchdog is the one that acts; an
    # NMT reset would make the drive fault first, by its abort connection option 0x6007.)
    pre_op = can.Message(arbitration_id=0x000, data=[0x80, 2], is_extended_id=False)
    rogue_frame_at(monkeypatch, captured, 0.8, pre_op)
    code, out = run(tmp_path, "watchdogs:\n  feedback_missing_cycles: 1000\n")
    assert_safe_stop(code, out, captured, "nmt_state")


def test_drive_leaving_operation_enabled_trips(
    tmp_path: Path, captured: Captured, monkeypatch: pytest.MonkeyPatch
) -> None:
    # An SDO download of controlword 0x0006 (shutdown) to node 1: 'ready to switch on'.
    shutdown = can.Message(
        arbitration_id=0x601, data=[0x2B, 0x40, 0x60, 0x00, 0x06, 0x00, 0, 0],
        is_extended_id=False,
    )
    rogue_frame_at(monkeypatch, captured, 0.8, shutdown)
    code, out = run(tmp_path, "")
    assert_safe_stop(code, out, captured, "drive_disabled")


def test_pose_outside_the_workspace_trips(tmp_path: Path, captured: Captured) -> None:
    # The drives' encoder zeros differ from what the host believes: at the start pose the host
    # computes q ≈ (3.043, −1.473) rad, where the five-bar is singular (measure < 0.001).
    body = "rig:\n  drives:\n    - {offset: -0.2022}\n    - {offset: 2.1162}\n"
    code, out = run(tmp_path, body)
    names = [name for name, _ in fatal_events(out)]
    assert code == 3
    assert names and names[0] in ("watchdog.workspace", "watchdog.singular_pose"), names
    assert_mcap_complete(out)


def test_non_finite_value_trips(
    tmp_path: Path, captured: Captured, monkeypatch: pytest.MonkeyPatch
) -> None:
    from psmc_hil.kinematics import FiveBar

    real = FiveBar.forward_jacobian_and_singularity  # the loop's call
    calls = {"n": 0}

    def poisoned(self: FiveBar, q: Any) -> Any:
        calls["n"] += 1
        p, J, measure = real(self, q)
        return ((math.nan, p[1]), J, measure) if calls["n"] > 300 else (p, J, measure)

    monkeypatch.setattr(FiveBar, "forward_jacobian_and_singularity", poisoned)
    code, out = run(tmp_path, "")
    assert_safe_stop(code, out, captured, "non_finite")


def test_overrun_streak_trips(
    tmp_path: Path, captured: Captured, monkeypatch: pytest.MonkeyPatch
) -> None:
    simulated_clock = gateway.SimulatedClock

    class LateClock:
        """Every reading is 2 ms late: each cycle's commands miss the next SYNC."""

        def __init__(self, medium: Any) -> None:
            self._clock = simulated_clock(medium)

        def now_ns(self) -> int:
            return self._clock.now_ns() + 2_000_000

        def __getattr__(self, name: str) -> Any:
            return getattr(self._clock, name)

    monkeypatch.setattr(gateway, "SimulatedClock", LateClock)
    code, out = run(tmp_path, "watchdogs:\n  feedback_missing_cycles: 1000\n")
    assert_safe_stop(code, out, captured, "overrun_streak")


def test_log_failure_trips(
    tmp_path: Path, captured: Captured, monkeypatch: pytest.MonkeyPatch
) -> None:
    states = {"n": 0}
    real_state = McapLogger.state

    def counting(self: McapLogger, rec: Any, t_ns: int) -> None:
        states["n"] += 1
        real_state(self, rec, t_ns)

    monkeypatch.setattr(McapLogger, "state", counting)
    monkeypatch.setattr(McapLogger, "failed", property(lambda self: states["n"] > 100))
    code, out = run(tmp_path, "")
    assert_safe_stop(code, out, captured, "log_failed")
