"""A run whose log dropped messages does not look clean (issue C4, psmc_hil/log_loss.py).

Drops happen only where the logger does not wait for its writer (real time). Here the run is
the deterministic lockstep rig, but its real ``McapLogger`` is built in real-time mode with a
writer thread and a ring of a few entries: the loop outruns the writer (it holds the GIL for
the interpreter's switch interval), so messages are really dropped and counted by the logger.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from test_gateway import assert_mcap_complete, run

import psmc_hil.gateway as gateway
from psmc_hil import log_loss
from psmc_hil.exit_codes import EXIT_LOG_INCOMPLETE, EXIT_OK, EXIT_SAFE_STOP
from psmc_hil.log.schemas import LogLevel
from psmc_hil.log.writer import LogStats, McapLogger
from psmc_hil.replay.reader import read_log


@pytest.fixture
def dropping_logger(monkeypatch: pytest.MonkeyPatch) -> None:
    def realtime_logger(*args: Any, **kwargs: Any) -> McapLogger:
        kwargs.update(mode="realtime", writer="thread", queue_size=4)
        return McapLogger(*args, **kwargs)

    monkeypatch.setattr(gateway, "McapLogger", realtime_logger)


@pytest.mark.usefixtures("dropping_logger")
def test_a_run_whose_log_dropped_messages_exits_1_and_says_so(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Measured before: the same run exited 0; only the summary's '(N dropped)' told."""
    code, out = run(tmp_path, "", duration=0.3)
    captured = capsys.readouterr()
    assert code == EXIT_LOG_INCOMPLETE
    assert_mcap_complete(out)
    log = read_log(out)
    errors = [text for _, level, name, text in log.events
              if level == LogLevel.ERROR and name == "gateway"]
    assert any(t.startswith("log incomplete: ") and "messages dropped" in t for t in errors)
    assert "log incomplete: " in captured.out  # the summary
    last = captured.err.strip().splitlines()[-1]
    assert last.startswith("psmc-hil: log incomplete: ") and last.endswith(": exit 1"), last
    assert "Traceback" not in captured.err


def test_a_safe_stop_stays_3_and_a_clean_log_changes_nothing() -> None:
    lossy = LogStats(written={}, dropped={"/can/rx": 2, "/psmc/state": 0}, bytes=0, chunks=0)
    clean = LogStats(written={}, dropped={"/can/rx": 0}, bytes=0, chunks=0)
    assert log_loss.exit_code(EXIT_OK, lossy) == EXIT_LOG_INCOMPLETE
    assert log_loss.exit_code(EXIT_SAFE_STOP, lossy) == EXIT_SAFE_STOP
    assert log_loss.exit_code(EXIT_OK, clean) == EXIT_OK
    assert log_loss.summary_line(clean) is None
    assert log_loss.summary_line(lossy) == (
        "log incomplete: 2 messages dropped (/can/rx 2); cycles with a drop before them are "
        "flagged LOG_DROPS"
    )
