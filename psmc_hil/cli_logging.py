"""The command line's handler of the ``psmc_hil`` logger (library code installs none).

``-q``/``-v`` move its level: ``-v`` DEBUG, none INFO, ``-q`` WARNING, ``-qq`` ERROR.
Records below WARNING go to stdout as their bare message (the run summary among them);
WARNING and above to stderr as ``psmc-hil: warning: ...``, folded to one line each.
"""

from __future__ import annotations

import logging
import sys

LOGGER_NAME = "psmc_hil"
_LEVELS = (logging.ERROR, logging.WARNING, logging.INFO, logging.DEBUG)
_DEFAULT = _LEVELS.index(logging.INFO)


class _CliHandler(logging.Handler):
    """Writes to the ``sys.stdout``/``sys.stderr`` of the moment (not those of its creation)."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            text = self.format(record)
            if record.levelno < logging.WARNING:
                print(text, file=sys.stdout)
            else:
                line = " ".join(text.split())
                print(f"psmc-hil: {record.levelname.lower()}: {line}", file=sys.stderr)
        except Exception:  # a closed pipe must not stop the run; logging's own convention
            self.handleError(record)


def level_for(verbose: int, quiet: int) -> int:
    """The ``psmc_hil`` logger's level for ``-v`` × ``verbose`` and ``-q`` × ``quiet``."""
    index = min(max(_DEFAULT + verbose - quiet, 0), len(_LEVELS) - 1)
    return _LEVELS[index]


def configure_logging(verbose: int = 0, quiet: int = 0) -> logging.Logger:
    """Install (or replace) the CLI's handler on the ``psmc_hil`` logger and set its level."""
    logger = logging.getLogger(LOGGER_NAME)
    for handler in [h for h in logger.handlers if isinstance(h, _CliHandler)]:
        logger.removeHandler(handler)
    logger.addHandler(_CliHandler())
    logger.setLevel(level_for(verbose, quiet))
    return logger
