"""The listeners of the SDO phases' Notifier that watch the bus itself: receive errors, and
the CAN controller's bus-off and restart as SocketCAN reports them (error frames only).

Kept apart from :mod:`drivers.cia402.group` because that module is compiled
(psmc_native.py) and a compiled class cannot derive from ``can.Listener``.
"""

from __future__ import annotations

import threading
import time
from typing import Final

import can

from cia402.frames import CAN_ERR_BUSOFF, CAN_ERR_RESTARTED

#: Notifier poll period during SDO phases, s: bounds how long stopping it takes, and bring-up
#: stops it after the drives are enabled (at 20 ms their first command came up to 20 ms later).
NOTIFIER_POLL_S: Final = 0.002
#: The pause after a receive error, s.
RECEIVE_ERROR_PAUSE_S: Final = 0.02


class ReceiveErrors(can.Listener):
    """Keeps the Notifier thread quiet and slow when the bus fails under it.

    python-can's Notifier re-raises an unhandled receive error on its thread (a traceback on
    stderr) and retries at once when it is handled; this handles it, remembers the first one
    for the events, and pauses (:data:`RECEIVE_ERROR_PAUSE_S`) so that a dead bus is not polled
    in a busy loop.
    """

    def __init__(self) -> None:
        self.error: Exception | None = None

    def on_message_received(self, msg: can.Message) -> None:
        """Frames are for canopen's listener."""

    def on_error(self, exc: Exception) -> None:
        """Remember the first receive error; pause before the Notifier retries."""
        if self.error is None:
            self.error = exc
        time.sleep(RECEIVE_ERROR_PAUSE_S)


class BusOffWatch(can.Listener):
    """The controller's bus-off and restart, from the error frames (``CAN_ERR_BUSOFF``,
    ``CAN_ERR_RESTARTED`` in the id: SocketCAN's only report of them; canopen ignores error
    frames). Written on the Notifier thread, read by bring-up's thread.

    :ivar bus_offs: bus-off reports so far.
    :ivar off: a bus-off was reported and no restart after it.
    """

    def __init__(self) -> None:
        self.bus_offs = 0
        self.off = False
        self._restarted = threading.Event()

    def on_message_received(self, msg: can.Message) -> None:
        """Take an error frame's class; other frames are for canopen's listener."""
        if not msg.is_error_frame:
            return
        if msg.arbitration_id & CAN_ERR_BUSOFF:
            self._restarted.clear()
            self.off = True
            self.bus_offs += 1
        if msg.arbitration_id & CAN_ERR_RESTARTED:
            self.off = False
            self._restarted.set()

    def wait_restart(self, timeout_s: float) -> bool:
        """Whether the bus is back, waiting up to ``timeout_s`` (wall clock) for a restart."""
        return not self.off or self._restarted.wait(timeout_s)
