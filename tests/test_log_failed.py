"""A log writer that fails (disk full, emulated with RLIMIT_FSIZE) trips log_failed in bounded,
deterministic time, and the run never exits 0 with a log that lost data.

Bound (psmc_hil.log.writer): the loop sees a failed write within 2 × log.flush_interval
(0.25 s by default) of log time of the first message that could not be written; in lockstep
at a deterministic point.
"""

from __future__ import annotations

import re
import resource
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from psmc_hil.replay.reader import read_log

ROOT = Path(__file__).resolve().parent.parent
FLUSH_INTERVAL = 0.25
LIMIT_BYTES = 300_000  # the 4 s run writes about 1.5 MB


def _run_with_file_limit(
    out: Path, limit_bytes: int | None = LIMIT_BYTES, duration: float = 4.0
) -> subprocess.CompletedProcess[str]:
    def limit() -> None:
        if limit_bytes is not None:
            resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))

    exe = shutil.which("psmc-hil", path=str(Path(sys.executable).parent))
    assert exe is not None
    return subprocess.run(
        [exe, "run", "--config", str(ROOT / "configs" / "virtual.yaml"), "--virtual",
         "--duration", str(duration), "--out", str(out)],
        preexec_fn=limit, capture_output=True, text=True, timeout=300, check=False,
    )


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_FSIZE semantics")
def test_disk_full_trips_log_failed_within_the_bound_and_deterministically(
    tmp_path: Path,
) -> None:
    trips = []
    for name in ("a", "b"):
        out = tmp_path / f"{name}.mcap"
        done = _run_with_file_limit(out)
        assert done.returncode == 3, done.stderr
        found = re.search(r"watchdog log_failed at t=(-?[0-9.]+) s", done.stderr)
        assert found, done.stderr
        t_trip = float(found.group(1))
        assert out.stat().st_size <= LIMIT_BYTES
        states = read_log(out).states  # salvaged: the file was cut back to its last record
        t_last = float(states["t"][-1])  # experiment time, as the trip's t=
        assert 0.0 <= t_trip - t_last <= 2 * FLUSH_INTERVAL + 0.001, (t_trip, t_last)
        trips.append((t_trip, len(states)))
    assert trips[0] == trips[1]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_FSIZE semantics")
def test_a_write_failing_only_at_close_does_not_exit_0(tmp_path: Path) -> None:
    """The last chunks and the summary are written when the log closes, after the loop: a full
    disk there used to end the run with exit 0 and a log without its end."""
    full = tmp_path / "full.mcap"
    assert _run_with_file_limit(full, None, 1.0).returncode == 0
    out = tmp_path / "cut.mcap"
    # 1000 bytes short: inside the summary written at close, and more than the run-to-run
    # difference of the compressed chunks (lockstep log times start at the real start time)
    done = _run_with_file_limit(out, full.stat().st_size - 1000, 1.0)
    assert done.returncode == 3, done.stderr
    assert "psmc-hil: log_failed: the log lost data it was given: writing" in done.stderr
