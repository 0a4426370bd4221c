"""The start of a real-time run: its real-time settings are in place before any drive is
enabled (locking the memory takes ~0.1 s, an enabled drive would wait that long for its first
command), with SCHED_FIFO the process's other threads run just below the loop, and after the
run every thread has its scheduling back."""

from __future__ import annotations

import contextlib
import io
import os
import threading
from pathlib import Path

from psmc_hil.config import load_config
from psmc_hil.gateway import run_gateway
from psmc_hil.options import RunOptions
from psmc_hil.replay.reader import read_log

ROOT = Path(__file__).resolve().parent.parent


def test_real_time_settings_come_before_the_drives_are_enabled(tmp_path: Path) -> None:
    config = load_config(ROOT / "configs" / "virtual-realtime.yaml", virtual=True)
    out = tmp_path / "rt.mcap"
    me = threading.get_native_id()
    before = os.sched_getscheduler(me), os.sched_getparam(me).sched_priority
    idle = threading.Event()
    other = threading.Thread(target=idle.wait, args=(30.0,), name="bystander")
    other.start()
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            code = run_gateway(config.with_overrides(duration=0.2),
                               RunOptions(virtual=True, realtime=True, out=out))
        # the calling process's threads keep their scheduling (an API user's, a notebook's)
        assert (os.sched_getscheduler(me), os.sched_getparam(me).sched_priority) == before
        assert other.native_id is not None
        assert os.sched_getscheduler(other.native_id) == before[0]
        locked = Path("/proc/self/status").read_text().split("VmLck:")[1].split()[0]
        assert locked == "0"  # and its memory unlocked again
    finally:
        idle.set()
        other.join()
    assert code in (0, 3)  # a loaded machine may trip the feedback watchdog: not tested here
    events = [(source, text) for _, _, source, text in read_log(out).events]
    settings = [i for i, (source, _) in enumerate(events) if source == "realtime"]
    enabled = [i for i, (_, text) in enumerate(events) if text == "operation enabled"]
    assert settings and enabled and max(settings) < min(enabled)
    texts = [events[i][1] for i in settings]
    if "SCHED_FIFO priority 50" in texts:  # permitted here (root or CAP_SYS_NICE)
        assert any(t.startswith("SCHED_FIFO priority 49 for the other threads (") and
                   "event-echo" in t and "bystander" in t for t in texts)
