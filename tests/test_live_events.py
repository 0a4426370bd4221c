"""Events reach stderr as they happen, from the echo's thread (psmc_hil.live.echo): while the
loop still runs, and a stderr that blocks stalls neither the loop, the safe stop nor the log.

Measured before: the lines were held back until the last cycle, then written by the main
thread before the stop and the log's close, so a blocked stderr held both."""

from __future__ import annotations

import fcntl
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from mcap.reader import make_reader
from mcap_ros2._dynamic import generate_dynamic

from psmc_hil.log import schemas

ROOT = Path(__file__).resolve().parent.parent
VIRTUAL = ROOT / "configs" / "virtual.yaml"
CLI = [sys.executable, "-c", "import sys; from psmc_hil.cli import main; sys.exit(main())"]
STATE = generate_dynamic(schemas.CYCLE_STATE_SCHEMA, schemas.CYCLE_STATE_TEXT)[
    schemas.CYCLE_STATE_SCHEMA
]
MAGIC = b"\x89MCAP0\r\n"
VOLTAGE = "voltage lost"


def _config(tmp: Path) -> Path:
    """1.5 s from t = 0, the drives' voltage lost at t = 0.3 s (a WARN event per drive)."""
    path = tmp / "cut.yaml"
    path.write_text(
        f"base: {VIRTUAL}\n"
        "scenario:\n  duration: 1.5\n  t0: 0.0\n  events:\n"
        "    - {kind: power_cut, start: 0.3, end: 0.8, mode: voltage}\n",
        encoding="utf-8",
    )
    return path


def _states(path: Path) -> list[object]:
    with path.open("rb") as f:
        return [
            STATE(m.data)
            for _s, _c, m in make_reader(f).iter_messages(topics=[schemas.TOPIC_STATE])
        ]


def test_an_event_line_comes_while_the_loop_runs(tmp_path: Path) -> None:
    """Paced lockstep (0.5 × wall time): on the event's line the test sends SIGINT; the run
    stops there, long before its end: the line came while the loop ran."""
    out = tmp_path / "run.mcap"
    proc = subprocess.Popen(
        [*CLI, "run", "--config", str(_config(tmp_path)), "--virtual", "--pace", "0.5",
         "--out", str(out)],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )
    assert proc.stderr is not None
    seen = []
    try:
        for line in proc.stderr:
            seen.append(line)
            if VOLTAGE in line:
                proc.send_signal(signal.SIGINT)
                break
        _, rest = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    stderr = "".join(seen) + rest
    assert proc.returncode == 0, stderr
    assert VOLTAGE in "".join(seen), stderr
    states = _states(out)
    assert states[-1].t < 1.2, states[-1].t  # type: ignore[attr-defined]  # the end is 1.5


def test_a_blocked_stderr_stalls_neither_the_loop_nor_the_stop(tmp_path: Path) -> None:
    """stderr is a pipe filled to the brim before the run: the first event line blocks the
    echo thread. The loop runs to its last cycle, the drives are stopped and the log is
    closed (its footer written) while that write still waits; reading the pipe lets the
    line and the process out."""
    out = tmp_path / "run.mcap"
    read_end, write_end = os.pipe()
    os.set_blocking(write_end, False)
    fcntl.fcntl(write_end, fcntl.F_SETPIPE_SZ, 4096)
    try:
        while True:
            os.write(write_end, b"x" * 4096)
    except BlockingIOError:
        pass
    os.set_blocking(write_end, True)
    proc = subprocess.Popen(
        [*CLI, "run", "--config", str(_config(tmp_path)), "--virtual", "--out", str(out)],
        stdout=subprocess.DEVNULL, stderr=write_end,
        # no Python warning at import (a stale build's) before the run: it would block there
        env={**os.environ, "PYTHONWARNINGS": "ignore"},
    )
    os.close(write_end)
    try:
        for _ in range(1200):  # the log's footer, while the process still waits on stderr
            if out.exists() and out.read_bytes()[-len(MAGIC):] == MAGIC:
                break
            assert proc.poll() is None, "exited with stderr blocked"
            time.sleep(0.1)
        else:
            raise AssertionError("the log was never closed: blocked by stderr")
        assert proc.poll() is None  # still blocked in the echo's write
        states = _states(out)
        assert len(states) == 1500 and states[-1].t > 1.49  # type: ignore[attr-defined]
        with os.fdopen(read_end, "rb") as pipe:
            stderr = pipe.read().decode()  # until the process exits
        read_end = -1
        assert proc.wait(timeout=60) == 0, stderr
    finally:
        if read_end >= 0:
            os.close(read_end)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert f"cia402.node1: {VOLTAGE}" in stderr and f"cia402.node2: {VOLTAGE}" in stderr
