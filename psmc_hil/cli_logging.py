"""The command line's console output: handlers on the ``psmc_hil`` loggers (the library has none).

- ``psmc_hil.report`` (the log file a run writes, its end-of-run summary): stdout, INFO and up;
- every other ``psmc_hil.*`` logger (events, safe stops, warnings): stderr, WARNING and up,
  INFO too when ``verbose``.

Messages are written as they are (they carry their own ``psmc-hil: ...`` prefix). The streams
are looked up when a record is written, so a replaced ``sys.stdout`` (pytest, a notebook) gets it.
"""

from __future__ import annotations

import contextlib
import logging
import sys
from collections.abc import Iterator

ROOT = "psmc_hil"
REPORT = "psmc_hil.report"


class _Console(logging.Handler):
    """Writes each record's message to ``sys.<stream>`` as it is at that moment."""

    def __init__(self, stream: str, level: int) -> None:
        super().__init__(level)
        self._stream = stream

    def emit(self, record: logging.LogRecord) -> None:
        try:
            out = getattr(sys, self._stream)
            out.write(record.getMessage() + "\n")
            out.flush()
        except Exception:
            self.handleError(record)


@contextlib.contextmanager
def console_logging(verbose: bool) -> Iterator[None]:
    """Install the console handlers for the duration of one command, then remove them."""
    root, report = logging.getLogger(ROOT), logging.getLogger(REPORT)
    stderr = _Console("stderr", logging.INFO if verbose else logging.WARNING)
    stdout = _Console("stdout", logging.INFO)
    levels = root.level, report.level, report.propagate
    root.setLevel(logging.INFO if verbose else logging.WARNING)
    report.setLevel(logging.INFO)
    report.propagate = False
    root.addHandler(stderr)
    report.addHandler(stdout)
    try:
        yield
    finally:
        root.removeHandler(stderr)
        report.removeHandler(stdout)
        root.setLevel(levels[0])
        report.setLevel(levels[1])
        report.propagate = levels[2]
