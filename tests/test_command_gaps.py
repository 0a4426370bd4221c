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
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from realtime_helpers import LAX_SETTINGS

from cia402.objects import COB_EMCY, COB_RPDO1, COB_SYNC, Command
from psmc_hil import gateway
from psmc_hil.config import load_config
from psmc_hil.options import RunOptions
from psmc_hil.overrides import Override, parse_assignments
from psmc_hil.replay.reader import LogData, read_log
from psmc_hil.rig_behind import RunSpan, behind_events

ROOT = Path(__file__).resolve().parent.parent
#: The virtual drives' SYNC and RPDO watchdogs (``rig.drives[].sync_timeout``), ns.
DRIVE_WATCHDOG_NS = 20_000_000


@dataclass
class Run:
    """A 0.3 s real-time run: its log, its RPDO1 frames with their controlwords, and when the
    rig's broker fell behind real time (the machine stalled it; wall clock as the log, ns)."""

    log: LogData
    rpdo: np.ndarray
    controlword: np.ndarray
    stalls: list[tuple[int, int]]

    def stall_in(self, start_ns: int, end_ns: int) -> str | None:
        """The first stall of 2 ms or more within ``[start_ns, end_ns]``, described."""
        for s, e in self.stalls:
            if e - s >= 2_000_000 and e > start_ns and s < end_ns:
                return f"{(e - s) / 1e6:.1f} ms from {(s - start_ns) / 1e6:+.1f} ms of its start"
        return None


@pytest.fixture
def slow_collector(monkeypatch: pytest.MonkeyPatch) -> None:
    """The collector takes 50 ms more per pass (a large heap)."""
    collect = gc.collect

    def slow_collect(*args: int) -> int:
        time.sleep(0.05)
        return collect(*args)

    monkeypatch.setattr(gc, "collect", slow_collect)


def run_once(out: Path, monkeypatch: pytest.MonkeyPatch, settings: list[Override]) -> Run:
    seen: list[tuple[list[tuple[int, int]], RunSpan]] = []

    def spy(spans: Sequence[tuple[int, int]], run: RunSpan, *args: Any) -> Any:
        seen.append((list(spans), run))
        return behind_events(spans, run, *args)

    monkeypatch.setattr(gateway, "behind_events", spy)
    config = load_config(ROOT / "configs" / "virtual-realtime.yaml", virtual=True)
    with contextlib.redirect_stdout(io.StringIO()):
        gateway.run_gateway(config.with_overrides(duration=0.3, settings=settings),
                            RunOptions(virtual=True, realtime=True, out=out))
    log = read_log(out)
    tx = log.frames_tx
    rpdo = tx[(tx["id"] > COB_RPDO1) & (tx["id"] <= COB_RPDO1 + 0x7F)]
    controlword = rpdo["data"][:, 0].astype(int) | (rpdo["data"][:, 1].astype(int) << 8)
    ((spans, span),) = seen
    states = log.states  # the loop's clock to the log's: cycle k began at t_start + k·T
    wall = int(states["stamp_ns"][0]) - span.t_start_ns - int(states["cycle"][0]) * span.period_ns
    stalls = [(s + wall, s + n + wall) for s, n in spans]
    return Run(log, rpdo, controlword, stalls)


def run_unstalled(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, settings: list[Override],
    window: Callable[[Run], tuple[int, int]],
) -> Run:
    """A run in whose measured ``window`` the machine let the rig run (up to three tries): a
    stall of the whole machine holds the gateway too, and no gateway can answer for it."""
    stall = None
    for attempt in range(3):
        run = run_once(tmp_path / f"rt{attempt}.mcap", monkeypatch, settings)
        stall = run.stall_in(*window(run))
        if stall is None:
            return run
    pytest.skip(f"the machine stalled the measured window in 3 runs (the last: {stall})")


#: A stall of the machine must not end the run early (the stop's own cases are below); the
#: drives' own watchdogs are kept (the test is about them).
LAX = [(key, value) for key, value in LAX_SETTINGS.items() if key.startswith("watchdogs.")]
#: Joint 1's drive falls silent: a ``feedback_missing`` safe stop.
SILENT = parse_assignments(["scenario.events=[{kind: silent, start: 0.15, end: 10.0, joint: 1}]"])


def _enabled(run: Run) -> list[int]:
    return [t for t, _, _, text in run.log.events if text == "operation enabled"]


def _first_command(run: Run) -> int:
    return int(run.rpdo["t_ns"][run.controlword == Command.ENABLE_OPERATION].min())


@pytest.mark.usefixtures("slow_collector")
def test_the_first_command_follows_the_enabling_before_the_drives_watchdogs_would_fire(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    run = run_unstalled(tmp_path, monkeypatch, LAX,
                        lambda run: (_enabled(run)[0], _first_command(run)))
    enabled = _enabled(run)
    assert len(enabled) == 2
    # from the last drive's enabling (the first drive also waits for the others': ~3 ms)
    assert _first_command(run) - enabled[-1] < DRIVE_WATCHDOG_NS


def _last_command(run: Run) -> int:
    return int(run.rpdo["t_ns"][run.controlword == Command.ENABLE_OPERATION].max())


@pytest.mark.parametrize(
    "settings",
    [LAX, SILENT],
    ids=["orderly end", "safe stop after a trip"],
)
@pytest.mark.usefixtures("slow_collector")
def test_the_stop_reaches_the_drives_before_their_watchdogs_fire(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, settings: list[Override]
) -> None:
    # from the loop's last command to the stop's last frame (node 1's state is checked below)
    run = run_unstalled(tmp_path, monkeypatch, settings,
                        lambda run: (_last_command(run), int(run.log.frames_tx["t_ns"].max())))
    log, rpdo, controlword = run.log, run.rpdo, run.controlword
    rx, tx = log.frames_rx, log.frames_tx
    last_command = _last_command(run)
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
