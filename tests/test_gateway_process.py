"""The gateway as a user runs it, in its own process: SIGINT, and ``kill -9`` in real time."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from mcap.reader import make_reader
from realtime_helpers import LAX_YAML

from psmc_hil.replay.reader import read_log

ROOT = Path(__file__).resolve().parent.parent
VIRTUAL = ROOT / "configs" / "virtual.yaml"
CLI = [sys.executable, "-c", "import sys; from psmc_hil.cli import main; sys.exit(main())"]


def start(args: list[str], tmp: Path) -> subprocess.Popen[str]:
    # TMPDIR: what a killed gateway cannot clean up (the rig's socket folder) stays in tmp.
    proc = subprocess.Popen(
        [*CLI, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True, env={**os.environ, "TMPDIR": str(tmp)},
    )
    assert proc.stdout is not None
    line = proc.stdout.readline()
    if "virtual bus broker:" in line:  # --realtime names its broker's socket first
        line = proc.stdout.readline()
    # "psmc-hil: logging to PATH": bring-up is under way
    assert "logging to" in line, line + (proc.stderr.read() if proc.stderr else "")
    return proc


def test_sigint_is_an_orderly_shutdown_with_exit_0(tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    proc = start(["run", "--config", str(VIRTUAL), "--virtual", "--duration", "600",
                  "--out", str(out)], tmp_path)
    time.sleep(2.0)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0, stderr
    assert "Traceback" not in stderr
    with out.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    log = read_log(out)
    assert len(log.states["cycle"]) > 100
    assert any("stopped by signal" in msg for _, _, _, msg in log.events)


def test_kill_9_in_realtime_loses_at_most_half_a_second(tmp_path: Path) -> None:
    config = tmp_path / "rt.yaml"
    # The test is about the log, not timing (realtime_helpers).
    config.write_text(
        f"base: {VIRTUAL}\n{LAX_YAML}drives: {{heartbeat_timeout: 30.0}}\n",
        encoding="utf-8",
    )
    out = tmp_path / "rt.mcap"
    proc = start(["run", "--config", str(config), "--virtual", "--realtime", "--duration",
                  "600", "--out", str(out)], tmp_path)
    try:
        deadline = time.monotonic() + 60
        while out.stat().st_size < 200_000 and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(1.0)
        assert proc.poll() is None, "the run ended before the kill: " + (
            proc.stderr.read() if proc.stderr else ""
        )
        killed_at = time.time_ns()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        # the orphaned log writer finishes the file by itself (psmc_hil.log.writer_process)
        deadline = time.monotonic() + 30
        while read_log(out).report.truncated and time.monotonic() < deadline:
            time.sleep(0.1)
    finally:
        if proc.poll() is None:
            proc.kill()
        if _group_alive(proc.pid):  # the broker and the drives, if they outlived the gateway
            os.killpg(proc.pid, signal.SIGKILL)
    log = read_log(out)
    assert not log.report.truncated, "the orphaned writer did not finish the file"
    assert "ended without closing the log" in log.events[-1].msg
    stamps = log.states["stamp_ns"]
    assert len(stamps) > 500, f"only {len(stamps)} cycle states read back"
    lost = (killed_at - int(stamps[-1])) / 1e9
    assert lost <= 0.5, f"the last {lost:.3f} s before the kill are missing"


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


def test_signals_during_the_safe_stop_are_recorded_and_the_stop_goes_on(tmp_path: Path) -> None:
    """Measured: the handlers were armed only around the loop, so a second Ctrl-C during the
    SDO phase raised KeyboardInterrupt mid-stop and a SIGTERM killed it. Now SIGINT and
    SIGTERM sent while the stop waits on a silent node are events; the stop ends with every
    node reported, the log closed, exit 3."""
    config = tmp_path / "rt.yaml"
    # The silent node 2 makes the stop wait 3 steps × 3 attempts × 0.3 s in real time. It is
    # silent from the first cycle (t0 = 0), so whatever trips first (its missing feedback
    # after 50 cycles, or an early drive fault of a loaded machine) finds it silent.
    config.write_text(
        f"base: {VIRTUAL}\n"
        "watchdogs: {feedback_missing_cycles: 50, overrun_streak: 100000}\n"
        "drives: {safe_stop_sdo_timeout: 0.3, safe_stop_timeout: 20.0}\n"
        "scenario:\n  t0: 0.0\n"
        "  events:\n    - {kind: silent, start: 0.0, end: 1000.0, joint: 1}\n",
        encoding="utf-8",
    )
    out = tmp_path / "rt.mcap"
    proc = start(["run", "--config", str(config), "--virtual", "--realtime", "--duration",
                  "600", "--out", str(out)], tmp_path)
    assert proc.stderr is not None
    lines = []
    try:
        for line in proc.stderr:  # the stop's errors are echoed as they happen
            lines.append(line)
            if "safe stop requested at" in line:
                break
        proc.send_signal(signal.SIGINT)
        proc.send_signal(signal.SIGTERM)
        _, rest = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    stderr = "".join(lines) + rest
    assert proc.returncode == 3, stderr
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr
    assert "node 1: disabled, confirmed by SDO" in stderr
    assert "node 2: silent (no SDO reply to statusword after 3 attempts)" in stderr
    events = [msg for _, _, _, msg in read_log(out).events]
    for name in ("SIGINT", "SIGTERM"):
        assert f"{name} during the shutdown: recorded, the stop went on" in events, events[-8:]
    with out.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
