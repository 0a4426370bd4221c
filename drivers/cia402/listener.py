"""The listener that keeps python-can's Notifier quiet when the bus fails under it.

Kept apart from :mod:`drivers.cia402.group` because that module is compiled
(psmc_native.py) and a compiled class cannot derive from ``can.Listener``.
"""

from __future__ import annotations

import time
from typing import Final

import can

#: Notifier poll period during SDO phases (bounds how long stopping it takes), and the pause
#: after a receive error, s.
NOTIFIER_POLL_S: Final = 0.02


class ReceiveErrors(can.Listener):
    """Keeps the Notifier thread quiet and slow when the bus fails under it.

    python-can's Notifier re-raises an unhandled receive error on its thread (a traceback on
    stderr) and retries at once when it is handled; this handles it, remembers the first one
    for the events, and waits one poll period so a dead bus is not polled in a busy loop.
    """

    def __init__(self) -> None:
        self.error: Exception | None = None

    def on_message_received(self, msg: can.Message) -> None:
        """Frames are for canopen's listener."""

    def on_error(self, exc: Exception) -> None:
        """Remember the first receive error; pause before the Notifier retries."""
        if self.error is None:
            self.error = exc
        time.sleep(NOTIFIER_POLL_S)
