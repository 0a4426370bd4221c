"""A request to end a run's loop early, in order (the run then exits 0, as after its duration).

The gateway installs no signal handler: whoever runs it decides what asks for a stop. The CLI
arms SIGINT/SIGTERM from the loop until the shutdown and the log's close are done
(:mod:`psmc_hil.cli_signals`); a library caller may call :meth:`StopRequest.set` from any
thread.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator


class StopRequest:
    """Checked by the loop once per cycle (``stop()``); :meth:`set` from any thread."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self.reason = ""
        #: every request source seen while armed, in order (e.g. ``"SIGINT"``); those after the
        #: loop ended are reported as events: they do not interrupt the stop
        self.received: list[str] = []
        self._at_loop_end = 0

    def set(self, reason: str = "request") -> None:
        """Ask the loop to stop at its next cycle; ``reason`` goes into the log's event."""
        if not self._event.is_set():
            self.reason = reason
            self._event.set()

    def __call__(self) -> bool:
        return self._event.is_set()

    def loop_ended(self) -> None:
        """The loop is over: the requests from now on came during the shutdown."""
        self._at_loop_end = len(self.received)

    @property
    def during_shutdown(self) -> list[str]:
        """The request sources received since :meth:`loop_ended` (all, if it was not called)."""
        return self.received[self._at_loop_end:]

    @contextlib.contextmanager
    def armed(self) -> Iterator[None]:
        """From the loop's start until the shutdown is done (a subclass hooks its sources in)."""
        yield
