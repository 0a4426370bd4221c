"""SIGINT/SIGTERM → an orderly stop of the run, for the command line only (main thread).

Armed from the loop's start until the shutdown and the log's close are done: a signal during
bring-up still interrupts (exit 130), one during the loop ends it in order (exit 0), and one
during the safe stop (a second Ctrl-C, a SIGTERM) is recorded and reported as an event while
the stop goes on: it never aborts it.
"""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Iterator
from types import FrameType

from psmc_hil.stop import StopRequest

_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class SignalStop(StopRequest):
    """A :class:`StopRequest` set by SIGINT or SIGTERM from the loop until the shutdown ends."""

    @contextlib.contextmanager
    def armed(self) -> Iterator[None]:
        def on_signal(signum: int, _frame: FrameType | None) -> None:
            # Only records (no logging here: the handler may run inside a held lock).
            self.received.append(signal.Signals(signum).name)
            self.set("signal")

        previous = {s: signal.signal(s, on_signal) for s in _SIGNALS}
        try:
            yield
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)
