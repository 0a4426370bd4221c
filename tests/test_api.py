"""The Python API: psmc_hil.run against the CLI, runs in threads, open_log's tables, quietness."""

from __future__ import annotations

import gc
import json
import logging
import sys
import threading
from pathlib import Path

import pandas as pd
import pytest
from mcap.reader import make_reader

import psmc_hil
from psmc_hil.cli import main
from psmc_hil.replay.reader import read_log
from psmc_hil.stop import StopRequest

ROOT = Path(__file__).resolve().parent.parent
VIRTUAL = ROOT / "configs" / "virtual.yaml"
#: A short experiment with both kinds of abnormal event (power cut, jump) and rest.
SHORT = ["--duration", "0.6"]
SHORT_OVERRIDES = {
    "scenario.t0": -0.1,
    "scenario.events": [
        {"kind": "power_cut", "start": 0.1, "end": 0.2},
        {"kind": "jump", "t": 0.3, "offset": [0.01, 0.0]},
    ],
}


def message_data(path: Path) -> list[tuple[str, bytes]]:
    """(topic, data) of every message, read by the mcap library (an independent decoder)."""
    with path.open("rb") as f:
        return [(ch.topic, bytes(m.data)) for _, ch, m in make_reader(f).iter_messages()]


def test_api_run_equals_the_cli_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cli_out, api_out = tmp_path / "cli.mcap", tmp_path / "api.mcap"
    sets = ["--set", "controller.H=0.05", "--set", "scenario.t0=-0.1",
            "--set", "scenario.events=[{kind: power_cut, start: 0.1, end: 0.2}, "
                     "{kind: jump, t: 0.3, offset: [0.01, 0.0]}]"]
    code = main(["run", "--config", str(VIRTUAL), "--virtual", *SHORT, "--seed", "3",
                 "--out", str(cli_out), *sets])
    assert code == 0
    assert "psmc-hil: logging to" in capsys.readouterr().out
    assert main(["replay", str(cli_out), "--json"]) == 0
    replay_json = json.loads(capsys.readouterr().out)

    result = psmc_hil.run(VIRTUAL, overrides={"controller.H": 0.05, **SHORT_OVERRIDES},
                          duration=0.6, seed=3, out=api_out)
    assert capsys.readouterr() == ("", "")  # quiet
    assert (result.exit_code, result.trip, result.log_path) == (0, "", api_out)
    assert message_data(api_out) == message_data(cli_out)
    assert len(message_data(api_out)) > 2000
    replay_json["file"] = api_out.name  # the only difference: the file's name
    assert result.summary == replay_json
    assert result.summary["events"][0]["kind"] == "torque_cut"


def test_a_safe_stop_is_a_result_with_its_trip(tmp_path: Path) -> None:
    out = tmp_path / "trip.mcap"
    result = psmc_hil.run(VIRTUAL, overrides={
        "scenario.t0": -0.1,
        "scenario.events": [{"kind": "silent", "start": 0.1, "end": 0.5, "joint": 1}],
    }, duration=0.4, out=out)
    assert result.exit_code == 3
    assert result.trip == "feedback_missing"
    assert result.summary["stop_reason"].startswith("watchdog.feedback_missing")


def test_two_runs_in_two_threads_log_what_each_logs_alone(tmp_path: Path) -> None:
    settings = [{"controller.H": 0.05}, {"controller.H": 0.2, "controller.L": 0.0}]

    def one(k: int, tag: str) -> None:
        result = psmc_hil.run(VIRTUAL, overrides={**settings[k], **SHORT_OVERRIDES},
                              duration=0.6, seed=k, out=tmp_path / f"{tag}{k}.mcap")
        assert result.exit_code == 0

    for k in (0, 1):
        one(k, "alone")
    errors: list[BaseException] = []

    def in_thread(k: int) -> None:
        try:
            one(k, "thread")
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=in_thread, args=(k,)) for k in (0, 1)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    for k in (0, 1):
        assert message_data(tmp_path / f"thread{k}.mcap") == message_data(
            tmp_path / f"alone{k}.mcap")
    assert message_data(tmp_path / "alone0.mcap") != message_data(tmp_path / "alone1.mcap")
    assert gc.isenabled()  # the last run out restored the collector
    assert gc.get_freeze_count() == 0


def test_a_stop_request_from_another_thread_ends_the_run_in_order(tmp_path: Path) -> None:
    from psmc_hil.config import load_config
    from psmc_hil.gateway import run_gateway
    from psmc_hil.options import RunOptions

    out = tmp_path / "stopped.mcap"
    config = load_config(VIRTUAL, virtual=True).with_overrides(duration=600.0, log_path=out)
    stop = StopRequest()
    timer = threading.Timer(1.0, stop.set)
    timer.start()
    try:
        code = run_gateway(config, RunOptions(virtual=True, out=out), stop)
    finally:
        timer.cancel()
    assert code == 0
    log = read_log(out)
    assert 0 < len(log.states) < 600_000
    assert any(msg == "stopped by request: orderly shutdown" for *_, msg in log.events)


def test_the_library_logs_and_never_prints(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.INFO, logger="psmc_hil"):
        psmc_hil.run(VIRTUAL, duration=0.3, out=tmp_path / "x.mcap")
    assert capsys.readouterr() == ("", "")
    names = {r.name for r in caplog.records}
    assert {"psmc_hil.report", "psmc_hil.events"} <= names
    assert any("tracking (normal operation)" in r.getMessage() for r in caplog.records)


def test_open_log_gives_readable_dataframes(tmp_path: Path) -> None:
    out = tmp_path / "log.mcap"
    psmc_hil.run(VIRTUAL, overrides=SHORT_OVERRIDES, duration=0.6, out=out)
    log = psmc_hil.open_log(out)
    raw = read_log(out)
    states = log.states
    assert isinstance(states, pd.DataFrame) and len(states) == 600
    for column in ("cycle", "t", "stamp_ns", "p_x", "p_y", "p_d_x", "v_y", "f_star_x",
                   "q_left", "q_right", "tau_left", "tau_right", "tau_star_left",
                   "statusword_right", "kappa", "flags"):
        assert column in states.columns, column
    assert (states["p_y"].to_numpy() == raw.states["p"][:, 1]).all()
    assert (states["tau_right"].to_numpy() == raw.states["tau"][:, 1]).all()
    frames = log.frames
    assert list(frames.columns[:5]) == ["t", "direction", "id", "dlc", "data"]
    assert len(frames) == len(raw.frames_rx) + len(raw.frames_tx)
    assert frames["t"].is_monotonic_increasing
    sync = frames[(frames["id"] == 0x080) & (frames["direction"] == "tx")]
    assert len(sync) >= 600 and (sync["data"] == b"").all()
    rpdo = frames[frames["id"] == 0x201].iloc[0]
    assert len(rpdo["data"]) == rpdo["dlc"] > 0
    assert set(log.events["level"]) <= {"DEBUG", "INFO", "WARN", "ERROR", "FATAL"}
    assert (log.events["name"] == "timing").any()
    assert log.summary["cycles"] == 600


@pytest.mark.parametrize("fmt", ["parquet", "csv-state"])
def test_replay_exports_the_state_table(
    fmt: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log_path = tmp_path / "log.mcap"
    psmc_hil.run(VIRTUAL, duration=0.3, out=log_path)
    out = tmp_path / f"states.{fmt}"
    assert main(["replay", str(log_path), "--export", fmt, str(out)]) == 0
    assert f"300 cycle states written to {out}" in capsys.readouterr().err
    table = pd.read_parquet(out) if fmt == "parquet" else pd.read_csv(out)
    expected = psmc_hil.open_log(log_path).states
    assert list(table.columns) == list(expected.columns)
    pd.testing.assert_frame_equal(table, expected, check_dtype=fmt == "parquet")


def test_api_is_not_loaded_by_import_psmc_hil() -> None:
    code = "import sys, psmc_hil; print('pandas' in sys.modules, 'psmc_hil.gateway' in sys.modules)"
    import subprocess

    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True)
    assert done.stdout.split() == ["False", "False"]
