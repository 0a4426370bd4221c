"""psmc-hil: PSMC drive gateway over CAN.

The Python API (README "Python API"): :func:`run` one experiment, :func:`open_log` a log as
pandas tables. Imported on first use, so ``import psmc_hil`` stays light.
"""

import logging
from typing import Any

import psmc_native

psmc_native.select()  # first: compiled or source for the hot path

__version__ = "0.1.0"
__all__ = ["Log", "RunResult", "__version__", "open_log", "run"]

# The library logs through ``psmc_hil.*`` and installs no handler of its own: without this,
# logging's last-resort handler would print its warnings to stderr (the CLI adds the console).
logging.getLogger("psmc_hil").addHandler(logging.NullHandler())

_API = {"run", "open_log", "RunResult", "Log"}


def __getattr__(name: str) -> Any:
    if name in _API:
        from psmc_hil import api

        return getattr(api, name)
    raise AttributeError(f"module 'psmc_hil' has no attribute {name!r}")
