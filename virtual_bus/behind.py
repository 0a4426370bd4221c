"""When a wall-clock broker fell behind its bus: a millisecond or more late with its events.

A broker on the wall clock handles each bus event (a frame's end, a drive's timer) when it is
due, and reads a client's frame when it was sent. When it is done with the events due at a
time :data:`BEHIND_NS` or more after that time, or reads a frame that long after its send,
the simulated bus and drives stood still meanwhile: the machine did not run the broker's
thread (another process, a virtual machine's host), or its own work took that long. A
gateway then sees its drives answer late or not at all, which on real drives would be a fault
of the drives or the bus; here it is the simulation's. :class:`BehindLog` writes each such
interval as one line, ``START_NS LENGTH_NS`` (``time.monotonic_ns()``, shared by every
process of the machine), and :func:`read_behind` reads a file of them back, so a gateway can
tell its user which of its drives' silences were the rig's (``python -m virtual_bus serve
--behind-log FILE``).
"""

from __future__ import annotations

import contextlib
from typing import Final, TextIO

#: A due event handled this late, ns, is noted: one period of a 1 kHz loop.
BEHIND_NS: Final = 1_000_000
#: Lines written at most; later intervals are counted only (a machine that stalls all the
#: time must not fill a disk).
MAX_LINES: Final = 10_000

#: ``(start_ns, length_ns)``: from when an event was due, how long until it was handled.
Interval = tuple[int, int]


class BehindLog:
    """Where a broker notes that it fell behind; every method runs in the broker's thread.

    :param path: file to write the intervals to (created, truncated), or ``None``: only
        counted.
    :raises OSError: the file cannot be created.
    """

    def __init__(self, path: str | None = None) -> None:
        self.count = 0  #: intervals noted
        self.longest_ns = 0  #: the longest of them, ns
        self._file: TextIO | None = (
            open(path, "w", encoding="ascii", buffering=1) if path else None  # noqa: SIM115
        )
        self._lines = 0

    def note(self, due_ns: int, handled_ns: int) -> None:
        """What was due at ``due_ns`` was done at ``handled_ns`` (≥ :data:`BEHIND_NS` later)."""
        length = handled_ns - due_ns
        self.count += 1
        self.longest_ns = max(self.longest_ns, length)
        if self._file is not None and self._lines < MAX_LINES:
            self._lines += 1
            with contextlib.suppress(OSError):  # a full disk must not stop the bus
                self._file.write(f"{due_ns} {length}\n")

    def close(self) -> None:
        """Close the file; idempotent."""
        if self._file is not None:
            with contextlib.suppress(OSError):
                self._file.close()
            self._file = None


def read_behind(path: str) -> list[Interval]:
    """The intervals of a :class:`BehindLog` file, in order, overlapping ones merged.

    A missing or unreadable file is no interval; a line that is not two non-negative integers
    (a line cut short by a kill) is skipped.
    """
    try:
        with open(path, encoding="ascii", errors="replace") as f:
            lines = f.read().splitlines()
    except OSError:
        return []
    spans: list[Interval] = []
    for line in lines:
        fields = line.split()
        if len(fields) != 2 or not all(x.isdigit() for x in fields):
            continue
        spans.append((int(fields[0]), int(fields[1])))
    spans.sort()
    merged: list[Interval] = []
    for start, length in spans:
        if merged and start <= merged[-1][0] + merged[-1][1]:
            first, first_length = merged[-1]
            merged[-1] = (first, max(first_length, start + length - first))
        else:
            merged.append((start, length))
    return merged
