"""SIGINT/SIGTERM → an orderly stop of the run, for the command line only (main thread).

Armed around the loop only, as before the move out of the gateway: a signal during bring-up
still interrupts (exit 130), one during the loop ends it in order (exit 0).
"""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Iterator
from types import FrameType

from psmc_hil.stop import StopRequest

_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class SignalStop(StopRequest):
    """A :class:`StopRequest` set by SIGINT or SIGTERM while the loop runs."""

    @contextlib.contextmanager
    def armed(self) -> Iterator[None]:
        def on_signal(_signum: int, _frame: FrameType | None) -> None:
            self.set("signal")

        previous = {s: signal.signal(s, on_signal) for s in _SIGNALS}
        try:
            yield
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)
