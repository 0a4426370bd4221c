"""Event lines to :mod:`logging` as they happen, from a thread of their own.

The loop (and the safe stop) only put a line on a queue, which never waits; the echo thread
hands each line to its logger, whose handlers (the CLI's stderr, a notebook's handler) may be
as slow as they like: a stalled stderr stalls only this thread. At most ``limit`` lines wait;
beyond that they are counted and a line says how many more are in the log.
"""

from __future__ import annotations

import logging
import queue
import threading

#: Lines that may wait for a slow handler before further ones are only counted.
LIMIT = 1000
_STOP = None


class EventEcho:
    """A queue of ``(level, line)`` and the thread that logs them, in order.

    :param logger: where the lines go. :param limit: lines that may wait.
    """

    def __init__(self, logger: logging.Logger, limit: int = LIMIT) -> None:
        self._logger = logger
        self._limit = limit
        self._queue: queue.SimpleQueue[tuple[int, str] | None] = queue.SimpleQueue()
        self._dropped = 0
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="event-echo", daemon=True)
        self._thread.start()

    def put(self, level: int, line: str) -> None:
        """Queue one line for the logger. Never waits (after :meth:`close`: logs it at once)."""
        if self._closed:
            self._logger.log(level, line)
        elif self._queue.qsize() < self._limit:
            self._queue.put((level, line))
        else:
            self._dropped += 1

    def close(self) -> None:
        """Log what is queued, then end the thread (waits for the handlers). Idempotent."""
        self._closed = True
        if self._thread.is_alive():
            self._queue.put(_STOP)
            self._thread.join()
        if self._dropped:
            self._logger.warning("psmc-hil: %d more events in the log", self._dropped)
            self._dropped = 0

    def _run(self) -> None:
        while (item := self._queue.get()) is not None:
            self._logger.log(*item)
