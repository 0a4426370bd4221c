"""No enabled drive waits for the gateway, in real time: the first torque command follows the
enabling at once, and the stop the last command.

Measured: the stop's first frame went out 21-30 ms after the loop's last torque command (the
collector ran first, then the run's reports), so each drive held its last torque that long
without control, and the virtual drives' SYNC and RPDO watchdogs (20 ms) faulted them: every
real-time run ended with the drives in fault (0x6041 = 0x0218), after a trip as after an
orderly end. At the start the drives were enabled 35-53 ms before their first command (the
SDO phase's Notifier took up to its 20 ms poll to stop, then the collector ran). Here the
collector is made slow (50 ms, a large heap) to show the order.

The stop's gap is counted from the loop's last cycle (its last command or SYNC), which is what
the gateway decides. Once the whole machine stood still for 24.4 ms between a command and the
next cycle (a CI run: the rig said so, and the drives, stopped with it, did not fault); no
gateway can answer for that.
"""

from __future__ import annotations

import contextlib
import gc
import io
import time
from pathlib import Path

import numpy as np
import pytest
from realtime_helpers import LAX_WATCHDOG_SETTINGS

from cia402.objects import COB_EMCY, COB_RPDO1, COB_SYNC, Command
from psmc_hil.config import load_config
from psmc_hil.gateway import run_gateway
from psmc_hil.options import RunOptions
from psmc_hil.overrides import Override, parse_assignments
from psmc_hil.replay.reader import LogData, read_log

ROOT = Path(__file__).resolve().parent.parent
#: The virtual drives' SYNC and RPDO watchdogs (``rig.drives[].sync_timeout``), ns.
DRIVE_WATCHDOG_NS = 20_000_000


def run_slow_collector(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, settings: list[Override]
) -> tuple[LogData, np.ndarray, np.ndarray]:
    """A 0.3 s real-time run whose collector takes 50 ms more per pass: its log, and its RPDO1
    frames with their controlwords."""
    collect = gc.collect

    def slow_collect(*args: int) -> int:
        time.sleep(0.05)
        return collect(*args)

    monkeypatch.setattr(gc, "collect", slow_collect)
    config = load_config(ROOT / "configs" / "virtual-realtime.yaml", virtual=True)
    out = tmp_path / "rt.mcap"
    run = config.with_overrides(duration=0.3, settings=settings)
    with contextlib.redirect_stdout(io.StringIO()):
        run_gateway(run, RunOptions(virtual=True, realtime=True, out=out))
    log = read_log(out)
    tx = log.frames_tx
    rpdo = tx[(tx["id"] > COB_RPDO1) & (tx["id"] <= COB_RPDO1 + 0x7F)]
    controlword = rpdo["data"][:, 0].astype(int) | (rpdo["data"][:, 1].astype(int) << 8)
    return log, rpdo, controlword


def test_the_first_command_follows_the_enabling_before_the_drives_watchdogs_would_fire(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    log, rpdo, controlword = run_slow_collector(tmp_path, monkeypatch, LAX)
    enabled = [t for t, _, _, text in log.events if text == "operation enabled"]
    assert len(enabled) == 2
    first_command = int(rpdo["t_ns"][controlword == Command.ENABLE_OPERATION].min())
    # from the last drive's enabling (the first drive also waits for the others': ~3 ms)
    assert first_command - enabled[-1] < DRIVE_WATCHDOG_NS


#: A stall of the machine must not end the run early (the stop's own cases are below).
LAX = list(LAX_WATCHDOG_SETTINGS.items())
#: Joint 1's drive falls silent: a ``feedback_missing`` safe stop.
SILENT = parse_assignments(["scenario.events=[{kind: silent, start: 0.15, end: 10.0, joint: 1}]"])


@pytest.mark.parametrize(
    "settings",
    [LAX, SILENT],
    ids=["orderly end", "safe stop after a trip"],
)
def test_the_stop_reaches_the_drives_before_their_watchdogs_fire(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, settings: list[Override]
) -> None:
    log, rpdo, controlword = run_slow_collector(tmp_path, monkeypatch, settings)
    rx, tx = log.frames_rx, log.frames_tx
    last_command = int(rpdo["t_ns"][controlword == Command.ENABLE_OPERATION].max())
    stop = rpdo["t_ns"][(controlword == Command.QUICK_STOP) & (rpdo["t_ns"] > last_command)]
    assert stop.size, "no RPDO quick stop after the loop"
    syncs = tx["t_ns"][(tx["id"] == COB_SYNC) & (tx["t_ns"] < stop.min())]
    last_cycle = max(last_command, int(syncs.max()))
    assert int(stop.min()) - last_cycle < DRIVE_WATCHDOG_NS
    emcy = rx["t_ns"][(rx["id"] > COB_EMCY) & (rx["id"] <= COB_EMCY + 0x7F)]
    if not np.any(emcy < stop.min()):  # node 1 was healthy when the stop began (not a stall)
        node1 = next(text for _, _, source, text in log.events
                     if source == "cia402.safe_stop" and text.startswith("node 1:"))
        assert "0x6041 = 0x0250 (switch on disabled)" in node1, node1
