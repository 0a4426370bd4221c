"""A real-time virtual run on one CPU (a container or ``taskset`` with one): the broker hosting
the drives shares the loop's CPU, so the loop must not spin while it waits for feedback (at
SCHED_FIFO above the broker it kept the drives from answering until the deadline: every cycle
went without feedback and the run stopped after three)."""

from __future__ import annotations

import contextlib
import io
import os
from pathlib import Path

import numpy as np
from realtime_helpers import LAX_SETTINGS

from psmc_hil.config import load_config
from psmc_hil.gateway import run_gateway
from psmc_hil.log.schemas import CycleFlag
from psmc_hil.options import RunOptions
from psmc_hil.replay.reader import read_log

ROOT = Path(__file__).resolve().parent.parent


def test_on_one_cpu_the_loop_waits_without_spinning_and_gets_its_feedback(
    tmp_path: Path,
) -> None:
    config = load_config(ROOT / "configs" / "virtual-realtime.yaml", virtual=True)
    # Lax watchdogs: the stalls of a loaded machine do not end the run; the bug showed anyway
    # (no feedback in any cycle).
    patient = config.with_overrides(duration=0.5, settings=LAX_SETTINGS.items())
    out = tmp_path / "one.mcap"
    allowed = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(allowed)})
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            code = run_gateway(patient, RunOptions(virtual=True, realtime=True, out=out))
    finally:
        os.sched_setaffinity(0, allowed)
    log = read_log(out)
    assert any(
        source == "realtime" and "shares the loop's only CPU" in text
        for _, _, source, text in log.events
    )
    flags = np.asarray(log.states["flags"])
    missing = np.count_nonzero(flags & int(CycleFlag.FEEDBACK_MISSING))
    assert code == 0, [text for _, level, _, text in log.events if level >= 40]
    # 500 cycles planned; those a stall of the machine skipped are not logged (16-19 of them
    # under stalls of 15-35 ms injected every 0.5-2 s)
    assert len(flags) > 400 and missing < 100
