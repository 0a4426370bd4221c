"""The start of a real-time run: its real-time settings are in place before any drive is
enabled (locking the memory takes ~0.1 s, an enabled drive would wait that long for its first
command), and with SCHED_FIFO the process's other threads run just below the loop."""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

from psmc_hil.config import load_config
from psmc_hil.gateway import run_gateway
from psmc_hil.options import RunOptions
from psmc_hil.replay.reader import read_log

ROOT = Path(__file__).resolve().parent.parent


def test_real_time_settings_come_before_the_drives_are_enabled(tmp_path: Path) -> None:
    config = load_config(ROOT / "configs" / "virtual-realtime.yaml", virtual=True)
    out = tmp_path / "rt.mcap"
    with contextlib.redirect_stdout(io.StringIO()):
        code = run_gateway(config.with_overrides(duration=0.2),
                           RunOptions(virtual=True, realtime=True, out=out))
    assert code in (0, 3)  # a loaded machine may trip the feedback watchdog: not tested here
    events = [(source, text) for _, _, source, text in read_log(out).events]
    settings = [i for i, (source, _) in enumerate(events) if source == "realtime"]
    enabled = [i for i, (_, text) in enumerate(events) if text == "operation enabled"]
    assert settings and enabled and max(settings) < min(enabled)
    texts = [events[i][1] for i in settings]
    if "SCHED_FIFO priority 50" in texts:  # permitted here (root or CAP_SYS_NICE)
        assert any(t.startswith("SCHED_FIFO priority 49 for the other threads (") and
                   "event-echo" in t for t in texts)
