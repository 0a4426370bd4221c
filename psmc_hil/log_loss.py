"""A run whose log lost messages does not end looking clean (DESIGN.md "Reliability": the
writer falling behind).

In real time the loop never waits for the log writer: a message that finds the ring
(``log.queue_size``) full is dropped and counted, and the cycle goes on (DESIGN.md
"Logging is a tap"); the control does not depend on the log, so the run is not stopped for
it. What the log lost is said three ways: an ERROR event on ``/events`` at the end of the
run (also on stderr), a line of the end-of-run summary, and the exit code
:data:`~psmc_hil.exit_codes.EXIT_LOG_INCOMPLETE` (1) where the run would otherwise exit 0
(a safe stop's 3 stays 3). Lockstep waits for the writer and drops nothing, so it never
gets here unless the writer failed (then the run is already a ``log_failed`` safe stop).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping
from typing import Final, Protocol

from psmc_hil.exit_codes import EXIT_LOG_INCOMPLETE, EXIT_OK
from psmc_hil.log.schemas import LogLevel
from psmc_hil.log.writer import LogStats, McapLogger

#: How long the end-of-run event waits for room in the ring (real time: the writer drains).
DRAIN_WAIT_S: Final = 0.5
_POLL_S: Final = 0.005
_LOG = logging.getLogger("psmc_hil.gateway")
_SOURCE: Final = "gateway"


class _Events(Protocol):
    """The gateway's event sink."""

    def event(self, level: int, name: str, text: str) -> None: ...


def per_topic(dropped: Mapping[str, int]) -> str:
    """``/can/rx 12, /psmc/state 3``: the topics that lost messages."""
    return ", ".join(f"{topic} {count}" for topic, count in dropped.items() if count)


def report_in_log(
    logger: McapLogger, events: _Events, sleep: Callable[[float], None] = time.sleep
) -> None:
    """Before the log is closed: an ERROR event when messages were dropped so far.

    Waits (at most :data:`DRAIN_WAIT_S`) for the writer to empty the ring first, so the event
    itself finds room; one that still finds none is counted with the others.
    """
    if not logger.dropped:
        return
    deadline = time.monotonic() + DRAIN_WAIT_S
    while logger.pending and time.monotonic() < deadline:
        sleep(_POLL_S)
    events.event(
        LogLevel.ERROR,
        _SOURCE,
        f"log incomplete: {logger.dropped} messages dropped because the log writer fell "
        "behind (log.queue_size); the run ends with exit 1 unless a safe stop exits 3",
    )


def summary_line(stats: LogStats) -> str | None:
    """The summary's line about lost messages; None when nothing was lost."""
    if not stats.dropped_total:
        return None
    return (
        f"log incomplete: {stats.dropped_total} messages dropped ({per_topic(stats.dropped)}); "
        "cycles with a drop before them are flagged LOG_DROPS"
    )


def exit_code(code: int, stats: LogStats) -> int:
    """``code``, but :data:`~psmc_hil.exit_codes.EXIT_LOG_INCOMPLETE` for a clean run whose log
    lost messages (one line on stderr)."""
    if code != EXIT_OK or not stats.dropped_total:
        return code
    _LOG.error(
        "psmc-hil: log incomplete: %d messages dropped (%s): exit %d",
        stats.dropped_total,
        per_topic(stats.dropped),
        EXIT_LOG_INCOMPLETE,
    )
    return EXIT_LOG_INCOMPLETE
