"""The exit codes of ``psmc-hil`` and its subcommands, and of :func:`psmc_hil.run` (README).

``1`` means "ran, but the result is not clean" and is named where a subcommand uses it
(``replay --verify``: a deviation; ``sweep``: points missing; ``run``: the log lost messages,
:data:`EXIT_LOG_INCOMPLETE`).
"""

from __future__ import annotations

from typing import Final

EXIT_OK: Final = 0  #: done, every drive confirmed disabled at the end
#: done and stopped cleanly, but the log lost messages (real time: the writer fell behind)
EXIT_LOG_INCOMPLETE: Final = 1
EXIT_USAGE: Final = 2  #: bad command line or configuration; nothing moved
EXIT_SAFE_STOP: Final = 3  #: a fault ended the run in the safe state
EXIT_INTERRUPTED: Final = 130  #: Ctrl-C before a run began
