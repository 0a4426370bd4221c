"""Summary metrics, unit decoding and ``--verify`` on synthetic logs with known answers."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from replay_fixtures import (
    DRIVES,
    NM_PER_PERMILLE,
    POS1_START,
    POS1_STEP,
    Expected,
    pulse_config,
    write_law_log,
    write_pulse_log,
)

from drivers.cia402.units import JointUnits
from psmc_hil.log.schemas import CycleFlag
from psmc_hil.replay.analysis import (
    AnalysisOptions,
    bus_load,
    frame_bits,
    summarize,
    trajectory_end,
)
from psmc_hil.replay.reader import FRAME_DTYPE, LogData, ReadReport, read_log, state_dtype
from psmc_hil.replay.units import UnitsError, decode_joints, drive_constants
from psmc_hil.replay.verify import Deviation, VerifyError, verify

E = Expected()


@pytest.fixture(scope="module")
def pulse(tmp_path_factory: pytest.TempPathFactory) -> LogData:
    path = tmp_path_factory.mktemp("analysis") / "pulse.mcap"
    write_pulse_log(path)
    return read_log(path)


def _with_config(log: LogData, config: dict[str, object]) -> LogData:
    metadata = dict(log.metadata)
    metadata["psmc_hil.config"] = {"yaml": yaml.safe_dump(config)}
    return dataclasses.replace(log, metadata=metadata)


# ----------------------------------------------------------------------------- summary


def test_summary_of_the_pulse_log(pulse: LogData) -> None:
    s = summarize(pulse)
    assert s.cycles == E.cycles
    assert s.duration == pytest.approx(E.duration)
    assert s.period == 0.001
    assert s.deadline_missed == E.deadline_missed
    assert s.flags == {"DEADLINE_MISSED": 7, "DRIVES_NOT_ENABLED": 500, "SATURATED": 300}
    assert s.kappa.min == E.kappa_min
    assert s.kappa.mean == pytest.approx(E.kappa_mean)
    assert s.kappa.saturated_fraction == pytest.approx(E.kappa_saturated)
    assert [t.max_abs for t in s.torques] == list(E.tau_max)
    assert [t.max_abs_cmd for t in s.torques] == pytest.approx(E.tau_cmd_max)
    assert [t.limit for t in s.torques] == [30.0, 30.0]
    assert [t.node_id for t in s.torques] == [1, 2]
    assert s.torques[1].ratio == pytest.approx(29.5 / 30.0)
    assert s.tracking.rms == pytest.approx(E.tracking)
    assert s.tracking.max == pytest.approx(E.tracking)
    # 1.0 s to the recovery at 1.8 s, both ends included, are not normal operation.
    assert s.tracking.cycles == E.cycles - 801
    assert s.rest is not None
    assert s.rest.mean == pytest.approx(E.rest)
    assert s.rest.end == pytest.approx(2.999)
    assert s.log_events == {"info": 1, "warn": 1, "error": 1, "fatal": 1}
    assert s.first_error == "drive.2: undervoltage"
    assert s.stop_reason == "watchdog.test: safe stop: test"


def test_abnormal_event_metrics(pulse: LogData) -> None:
    (event,) = summarize(pulse).events
    assert event.kind == "torque_cut"
    assert event.source == "config+flags"
    assert (event.start, event.end) == pytest.approx((E.cut_start, E.cut_end))
    assert event.error_at_end == pytest.approx(E.error_at_end)
    assert event.overshoot == pytest.approx(E.overshoot)
    assert event.overshoot_y == pytest.approx(E.overshoot)
    assert event.recovery_time == pytest.approx(E.recovery_time)
    assert event.peak_speed == pytest.approx(E.peak_speed)


def test_tolerance_changes_the_recovery_time(pulse: LogData) -> None:
    # 5 mm: the 3 mm overshoot is inside; ‖e‖ falls below 5 mm at 1.65 s on the ramp.
    (event,) = summarize(pulse, AnalysisOptions(tolerance=5e-3)).events
    assert event.recovery_time == pytest.approx(0.15, abs=1.5e-3)
    # 0.1 mm: the normal 0.2 mm tracking error never gets inside.
    (event,) = summarize(pulse, AnalysisOptions(tolerance=1e-4)).events
    assert event.recovery_time is None


def test_cut_detected_from_flags_without_configured_event(pulse: LogData) -> None:
    config = pulse_config()
    config["scenario"] = {"events": []}
    (event,) = summarize(_with_config(pulse, config)).events
    assert event.source == "flags"
    assert (event.start, event.end) == pytest.approx((E.cut_start, E.cut_end))
    assert event.error_at_end == pytest.approx(E.error_at_end)


def test_cut_detected_from_zero_torque_actual_and_startup_ignored(pulse: LogData) -> None:
    config = pulse_config()
    config["scenario"] = {"events": []}
    states = pulse.states.copy()
    states["flags"] &= ~np.uint32(CycleFlag.DRIVES_NOT_ENABLED)
    states["flags"][:100] |= np.uint32(CycleFlag.DRIVES_NOT_ENABLED)  # bring-up: not a cut
    states["torque_cmd_raw"][1000:1500] = 5  # commanded, but nothing arrives
    log = dataclasses.replace(_with_config(pulse, config), states=states)
    (event,) = summarize(log).events
    assert (event.kind, event.source) == ("torque_cut", "flags")
    assert (event.start, event.end) == pytest.approx((E.cut_start, E.cut_end))
    # Shorter than min_cut_cycles: not a cut.
    states["torque_cmd_raw"][1000:1500] = 0
    states["torque_cmd_raw"][1000:1002] = 5
    assert summarize(dataclasses.replace(log, states=states)).events == []


def test_configured_jump_and_events_after_the_log(pulse: LogData) -> None:
    config = pulse_config()
    config["scenario"] = {
        "events": [
            {"kind": "power_cut", "start": 1.0, "end": 1.5},
            {"kind": "jump", "t": 2.5, "offset": [0.0, 0.01]},
            {"kind": "wall", "start": 5.0, "end": 6.0},
            {"kind": "wall", "point": [0, 0], "normal": [0, 1]},
            {"kind": "force", "start": 2.9, "end": 3.5, "force": [0, 10]},
        ]
    }
    events = summarize(_with_config(pulse, config)).events
    assert [(e.kind, e.start, e.end) for e in events] == [
        ("torque_cut", 1.0, 1.5),
        ("jump", 2.5, 2.5),
        ("contact", 2.9, 3.5),
    ]
    assert events[2].recovery_time is None and math.isnan(events[2].error_at_end)
    # The first recovery window now ends where the jump starts.
    assert events[0].recovery_time == pytest.approx(E.recovery_time)


def test_rest_waits_for_the_end_of_the_trajectory(pulse: LogData) -> None:
    config = pulse_config()
    config["trajectory"] = {"kind": "figure_eight", "Lambda": 2.4}  # ends at 9Λ/8 = 2.7 s
    rest = summarize(_with_config(pulse, config)).rest
    assert rest is not None and rest.start == pytest.approx(2.7)
    config["trajectory"] = {"kind": "figure_eight", "Lambda": 6.0}  # still moving at 3 s
    assert summarize(_with_config(pulse, config)).rest is None


@pytest.mark.parametrize(
    "text",
    [
        "scenario: 5\ntrajectory: figure_eight\nloop: [1]\nbus: x\njoints: {a: 1}\n",
        "scenario: {events: 7}\njoints: [3, {node_id: x}]\n",
        "[1, 2]\n",
        "{{{ not yaml",
    ],
)
def test_a_damaged_logged_configuration_is_ignored(pulse: LogData, text: str) -> None:
    metadata = {**pulse.metadata, "psmc_hil.config": {"yaml": text}}
    s = summarize(dataclasses.replace(pulse, metadata=metadata))
    assert s.cycles == E.cycles
    assert s.period == pytest.approx(1e-3)  # from the cycle times
    (event,) = s.events
    assert event.source == "flags"


def test_trajectory_end() -> None:
    assert trajectory_end({"trajectory": {"kind": "figure_eight", "Lambda": 6.0}}) == 6.75
    assert (
        trajectory_end({"trajectory": {"kind": "figure_eight", "figure_eight": {"Lambda": 8}}})
        == 9.0
    )
    assert trajectory_end({"trajectory": {"kind": "step", "t_step": 1.5}}) == 1.5
    assert trajectory_end({"trajectory": {"kind": "hold"}}) == -math.inf
    assert trajectory_end({}) == -math.inf


def test_summary_and_verify_of_a_log_without_states(tmp_path: Path) -> None:
    import can

    path = tmp_path / "frames.mcap"
    with can.Logger(str(path)) as writer:
        for k in range(3):
            writer.on_message_received(can.Message(timestamp=1.0 + k, arbitration_id=0x80, dlc=0))
    log = read_log(path)
    s = summarize(log)
    assert s.cycles == 0 and s.duration == 0.0
    assert s.events == [] and s.rest is None
    assert math.isnan(s.tracking.rms) and math.isnan(s.kappa.min)
    assert s.bus.frames == 3
    with pytest.raises(VerifyError, match="no cycle states"):
        verify(log)


# ----------------------------------------------------------------------------- bus load


def test_frame_bits_worst_case() -> None:
    dlc = np.array([0, 1, 8, 0, 8])
    ext = np.array([False, False, False, True, True])
    assert frame_bits(dlc, ext).tolist() == [55, 65, 135, 80, 160]


def _frames(t_ns: list[int], dlc: list[int], **flags: list[bool]) -> np.ndarray:
    out = np.zeros(len(t_ns), dtype=FRAME_DTYPE)
    out["t_ns"] = t_ns
    out["dlc"] = dlc
    for name, values in flags.items():
        out[name] = values
    return out


def test_bus_load_mean_and_peak() -> None:
    # 2 s: 10 frames of 8 bytes in the first second, none but one in the second.
    rx = _frames([k * 100_000_000 for k in range(10)] + [2_000_000_000], [8] * 11)
    tx = _frames([50_000_000], [0], is_error=[True])  # error frames do not count
    load = bus_load(rx, tx, 1_000_000, 1.0)
    assert load.frames == 11
    assert load.mean == pytest.approx(11 * 135e-6 / 2.0)
    assert load.peak == pytest.approx(10 * 135e-6)
    rtr = bus_load(_frames([0, 10**9], [8, 8], is_rtr=[True, True]), _frames([], []), 500_000, 1.0)
    assert rtr.mean == pytest.approx(2 * 55 / 500_000)


def test_bus_load_of_the_pulse_log(pulse: LogData) -> None:
    load = summarize(pulse).bus
    assert load.frames == E.frames
    span = (E.cycles - 1) * 1e-3 + 0.5e-3
    assert load.mean == pytest.approx(E.cycles * E.bus_peak * 1e-3 / span)
    # steady traffic: the peak is the per-cycle load, and never below the mean
    assert load.peak == pytest.approx(E.bus_peak, rel=1e-3) and load.peak >= load.mean


# ----------------------------------------------------------------------------- units


def test_drive_constants_from_metadata() -> None:
    one, two = drive_constants({"psmc_hil.drives": DRIVES})
    assert (one.node_id, one.sign, one.offset, one.torque_limit) == (1, 1, 0.0, 30.0)
    assert (two.node_id, two.sign, two.offset) == (2, -1, 0.5)
    assert two.counts_per_rev == 131072 and two.gear_ratio == 100.0


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"node2.gear_ratio": None}, "node2.gear_ratio is missing"),
        ({"node1.sign": "2"}, "node1.sign must be 1 or -1"),
        ({"node1.counts_per_rev": "1.5"}, "counts_per_rev must be a positive integer"),
        ({"node1.offset": "abc"}, "node1.offset is not a number"),
        ({"node2.rated_torque_mNm": "inf"}, "node2.rated_torque_mNm is not a number"),
        ({"node1.rated_torque_mNm": "0"}, "rated_torque_mNm must be > 0"),
    ],
)
def test_bad_drive_metadata(change: dict[str, str | None], message: str) -> None:
    record = {k: v for k, v in {**DRIVES, **change}.items() if v is not None}
    with pytest.raises(UnitsError, match=message):
        drive_constants({"psmc_hil.drives": record})


def test_missing_drive_metadata() -> None:
    with pytest.raises(UnitsError, match=r"no psmc_hil\.drives"):
        drive_constants({})
    with pytest.raises(UnitsError, match="no node<N>"):
        drive_constants({"psmc_hil.drives": {"rated_torque_mNm": "3000"}})


def test_units_agree_with_the_driver_bit_for_bit() -> None:
    _, c = drive_constants({"psmc_hil.drives": DRIVES})
    driver = JointUnits(131072, 100.0, -1, 0.5, 3000)
    raw = [2**31 - 3, 2**31 - 1, -(2**31), -(2**31) + 5, 2**31 - 2, 7]
    assert c.angle(raw).tolist() == [driver.angle(r) for r in raw]
    permille = [-32768, -1000, -1, 0, 1, 333, 32767]
    assert c.torque(permille).tolist() == [driver.torque(p) for p in permille]


def test_decode_joints_from_the_logged_frames(pulse: LogData) -> None:
    constants = drive_constants(pulse.metadata)
    one, two = decode_joints(pulse.frames_rx, pulse.frames_tx, constants)
    k = np.arange(E.cycles)
    expected_q1 = (POS1_START + POS1_STEP * k) * (2 * math.pi / (131072 * 100.0))
    assert np.allclose(one.q, expected_q1, rtol=0, atol=1e-12)  # continuous across the int32 wrap
    assert np.all(np.diff(one.q) > 0)
    assert one.t_fb_ns.size == E.cycles and two.t_cmd_ns.size == E.cycles
    assert one.tau_cmd[0] == pytest.approx(33 * NM_PER_PERMILLE)
    assert two.tau_cmd[0] == pytest.approx(-67 * NM_PER_PERMILLE)
    assert np.all(one.tau_actual[1000:1500] == 0.0)
    assert set(one.statusword.tolist()) == {0x0237}
    assert set(two.controlword.tolist()) == {0x000F}


# ----------------------------------------------------------------------------- verify


@pytest.fixture(scope="module")
def law_log(tmp_path_factory: pytest.TempPathFactory) -> LogData:
    path = tmp_path_factory.mktemp("verify") / "law.mcap"
    write_law_log(path)
    return read_log(path)


def test_verify_is_bit_exact_on_a_lockstep_log(law_log: LogData) -> None:
    result = verify(law_log, tolerance=0.0)
    assert result.ok
    assert result.max_deviation == 0.0
    assert (result.checked, result.skipped, result.resets) == (1000, 200, 2)
    assert set(result.deviations) == {"f_star", "f", "kappa", "tau_star", "tau", "a", "da"}
    assert result.describe().startswith("verify: bit-exact: max deviation 0 ")


def test_verify_finds_a_changed_output(tmp_path: Path) -> None:
    path = tmp_path / "tampered.mcap"
    write_law_log(path, cycles=700, tamper=650)
    result = verify(read_log(path))
    assert not result.ok
    assert result.deviations["f"].max_abs == pytest.approx(1e-6, rel=1e-3)
    assert result.deviations["f"].cycle == 650
    assert result.deviations["tau"].max_abs == 0.0
    assert "DEVIATES" in result.describe()


def test_verify_counts_a_nan_output_as_a_deviation(law_log: LogData) -> None:
    states = law_log.states.copy()
    states["kappa"][700] = np.nan
    result = verify(dataclasses.replace(law_log, states=states))
    assert result.deviations["kappa"] == Deviation(math.inf, 700)
    assert not result.ok


def test_verify_without_the_idle_flags_deviates(law_log: LogData) -> None:
    # The flags say in which cycles the law did not run: without them the idle stretch (zero
    # outputs) and the restart after it match no continued law step.
    states = law_log.states.copy()
    states["flags"][:] = 0
    result = verify(dataclasses.replace(law_log, states=states), tolerance=0.0)
    assert (result.checked, result.skipped, result.resets) == (1200, 0, 1)
    assert not result.ok


def test_verify_needs_the_logged_configuration(pulse: LogData) -> None:
    with pytest.raises(VerifyError, match=r"no psmc_hil\.config"):
        verify(dataclasses.replace(pulse, metadata={}))


# ----------------------------------------------------------------------------- properties


def _states(errors: np.ndarray, flags: np.ndarray) -> np.ndarray:
    states = np.zeros(errors.shape[0], dtype=state_dtype(2, 2))
    states["t"] = np.arange(errors.shape[0]) * 1e-3
    states["p_d"][:, 1] = 0.5
    states["p"] = states["p_d"] - errors
    states["kappa"] = 1.0
    states["flags"] = flags
    return states


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    cut=st.tuples(st.integers(10, 150), st.integers(3, 100)),
    decay=st.floats(5.0, 200.0),
    ring=st.floats(0.0, 1.0),
    noise=st.sampled_from([0.0, 1e-5, 5e-4, 3e-3]),
    tolerance=st.sampled_from([1e-4, 1e-3, 5e-3]),
)
def test_recovery_definitions_hold(
    seed: int,
    cut: tuple[int, int],
    decay: float,
    ring: float,
    noise: float,
    tolerance: float,
) -> None:
    """A cut, then an exponential (optionally ringing) recovery in a random direction, plus
    noise: the summary's figures obey their definitions."""
    n = 400
    rng = np.random.default_rng(seed)
    start, length = cut
    end = start + length
    direction = rng.normal(size=2)
    direction /= np.linalg.norm(direction)
    tau = np.arange(n - end) * 1e-3
    shape = np.exp(-decay * tau) * np.cos(ring * 60.0 * tau)
    errors = rng.normal(scale=noise, size=(n, 2))
    errors[start:end] += 0.02 * direction
    errors[end:] += 0.02 * shape[:, None] * direction
    flags = np.zeros(n, dtype=np.uint32)
    flags[start : start + length] = CycleFlag.DRIVES_NOT_ENABLED
    log = LogData(
        states=_states(errors, flags),
        frames_rx=np.zeros(0, dtype=FRAME_DTYPE),
        frames_tx=np.zeros(0, dtype=FRAME_DTYPE),
        events=[],
        metadata={},
        report=ReadReport(),
    )
    s = summarize(log, AnalysisOptions(tolerance=tolerance))
    (event,) = s.events
    t = log.states["t"]
    norm = np.linalg.norm(errors, axis=1)
    assert event.start == pytest.approx(t[start]) and event.end == pytest.approx(t[end])
    assert event.error_at_end == pytest.approx(norm[end])
    assert event.overshoot >= 0.0 and event.overshoot_y >= 0.0
    u = errors[end] / norm[end]
    assert event.overshoot == pytest.approx(max(0.0, -float(np.min(errors[end:] @ u))))
    after = norm[end:]
    if event.recovery_time is None:
        assert after[-1] > tolerance
        assert s.tracking.cycles == start
    else:
        k = end + round(event.recovery_time / 1e-3)
        assert np.all(norm[k:] <= tolerance)
        assert k == end or norm[k - 1] > tolerance
        assert s.tracking.cycles == start + (n - 1 - k)
        assert event.peak_speed == 0.0  # v is zero in these states
    if s.tracking.cycles:
        assert s.tracking.max <= max(norm[:start].max(initial=0.0), tolerance) + 1e-15
