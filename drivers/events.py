"""Where the driver reports what it does: bring-up steps, state changes, faults.

The gateway implements :class:`EventSink` (it stamps the time and writes
``rcl_interfaces/msg/Log`` records to the ``/events`` topic). Levels are those of
``rcl_interfaces/msg/Log``.
"""

from __future__ import annotations

from enum import IntEnum
from typing import Protocol


class Level(IntEnum):
    """Event severity, numerically equal to ``rcl_interfaces/msg/Log`` levels."""

    DEBUG = 10
    INFO = 20
    WARN = 30
    ERROR = 40
    FATAL = 50


class EventSink(Protocol):
    """Receiver of driver events. Must not block: it is called from the cyclic path."""

    def event(self, level: int, name: str, text: str) -> None:
        """Record one event.

        :param level: one of :class:`Level` (10 DEBUG … 50 FATAL).
        :param name: the reporting component, e.g. ``"cia402.node2"``.
        :param text: one line of human-readable text.
        """
