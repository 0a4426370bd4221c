"""The command line's console output: one handler on the ``psmc_hil`` logger (the library has none).

Installed for one command and removed after it (:func:`console_logging`), so the Python API,
threads and notebooks never inherit it. Where a record goes:

- ``psmc_hil.events`` (the drivers' and the gateway's events) and anything at WARNING or
  above: stderr, one line each; a message without its own ``psmc-hil`` prefix gets
  ``psmc-hil: <level>: ``;
- everything else below WARNING (``psmc_hil.report``: the log file a run writes, its
  end-of-run summary; check-config's ``ok`` line): stdout, as it is.

``-q``/``-v`` move the level of ``psmc_hil``: ``-v`` DEBUG, none INFO, ``-q`` WARNING (no
summary), ``-qq`` ERROR; ``psmc_hil.report.products`` (what the user asked for and can reach
only by it: the live view's address) stays at INFO whatever ``-q``. Events are one step
quieter (WARNING and up unless ``-v`` or a terminal), but a warning event shows unless ``-qq``
(``-q`` in CI, piped, still shows "voltage lost"). The streams are looked up when a record
is written, so a replaced ``sys.stdout`` (pytest, a notebook) gets it.
"""

from __future__ import annotations

import contextlib
import logging
import sys
from collections.abc import Iterator

LOGGER_NAME = "psmc_hil"
EVENTS = "psmc_hil.events"
#: Lines shown whatever ``-q`` (module docstring).
PRODUCTS = "psmc_hil.report.products"
_LEVELS = (logging.ERROR, logging.WARNING, logging.INFO, logging.DEBUG)
_DEFAULT = _LEVELS.index(logging.INFO)
_PREFIX = "psmc-hil"


def level_for(verbose: int, quiet: int) -> int:
    """The ``psmc_hil`` logger's level for ``-v`` × ``verbose`` and ``-q`` × ``quiet``."""
    index = min(max(_DEFAULT + verbose - quiet, 0), len(_LEVELS) - 1)
    return _LEVELS[index]


class _Console(logging.Handler):
    """Writes each record to the ``sys.stdout``/``sys.stderr`` of the moment (see the module)."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            text = record.getMessage()
            if record.levelno >= logging.WARNING or record.name.startswith(EVENTS):
                text = " ".join(text.split())
                if not text.startswith(_PREFIX):
                    text = f"{_PREFIX}: {record.levelname.lower()}: {text}"
                out = sys.stderr
            else:
                out = sys.stdout
            out.write(text + "\n")
            out.flush()
        except Exception:  # a closed pipe must not stop the run; logging's own convention
            self.handleError(record)


@contextlib.contextmanager
def console_logging(verbose: int = 0, quiet: int = 0, terminal: bool = False) -> Iterator[None]:
    """Install the console handler for the duration of one command, then restore the loggers.

    :param verbose: how many ``-v``.
    :param quiet: how many ``-q``.
    :param terminal: stdout is a terminal: show INFO events too (as ``-v`` does).
    """
    root, events = logging.getLogger(LOGGER_NAME), logging.getLogger(EVENTS)
    products = logging.getLogger(PRODUCTS)
    saved = root.level, events.level, products.level
    handler = _Console()
    root.setLevel(level_for(verbose, quiet))
    quieter = level_for(max(verbose, 1 if terminal else 0) - 1, quiet)
    events.setLevel(min(quieter, max(root.level, logging.WARNING)))
    products.setLevel(min(logging.INFO, root.level))
    root.addHandler(handler)
    try:
        yield
    finally:
        root.removeHandler(handler)
        root.setLevel(saved[0])
        events.setLevel(saved[1])
        products.setLevel(saved[2])
