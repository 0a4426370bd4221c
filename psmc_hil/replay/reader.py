"""Read a gateway MCAP log into numpy arrays, fast, and salvage what a damaged file holds.

The entry point of ``psmc-hil replay``, the analysis, the exports and the benchmark:
:func:`read_log` gives a :class:`~psmc_hil.replay.logdata.LogData` (the arrays, events,
metadata and a :class:`~psmc_hil.replay.logdata.ReadReport`; layouts in
``psmc_hil.replay.logdata``), read in one pass by ``psmc_hil.replay.walk`` (the numpy
fast path over fixed-size records, and the salvage).

Salvage: a chunk whose CRC does not match, that does not decompress or whose records do
not parse is skipped and reported; a record with an impossible length makes the reader
search forward for the next intact chunk; a file that ends early (``kill -9``) gives
everything up to its last complete chunk. Nothing raises but :class:`LogReadError`, for a
file that cannot be used at all (missing, unreadable, not MCAP), or for an unknown schema
when ``strict=True``; every other problem is in the report (``report.describe()`` says
it in one line).
"""

from __future__ import annotations

import os

from psmc_hil.replay.logdata import (
    FRAME_DTYPE,
    Event,
    LogData,
    LogReadError,
    Progress,
    ReadReport,
    state_dtype,
)
from psmc_hil.replay.walk import LogWalker

__all__ = [
    "FRAME_DTYPE",
    "Event",
    "LogData",
    "LogReadError",
    "Progress",
    "ReadReport",
    "read_log",
    "state_dtype",
]


def read_log(
    path: str | os.PathLike[str], progress: Progress | None = None, *, strict: bool = False
) -> LogData:
    """Read a gateway MCAP log.

    :param path: the ``.mcap`` file.
    :param progress: called as ``progress(bytes_done, bytes_total)`` now and then.
    :param strict: raise on a channel whose schema is not the gateway's (else report it).
    :raises LogReadError: the file is missing or unreadable, not MCAP, or (strict) holds an
        unknown schema.
    """
    name = os.fspath(path)
    try:
        handle = open(name, "rb")  # noqa: SIM115 - closed below
    except OSError as exc:
        raise LogReadError(f"{name}: cannot open: {exc.strerror or exc}") from None
    with handle:
        try:
            size = os.fstat(handle.fileno()).st_size
            walker = LogWalker(handle, size, name, strict, progress)
            return walker.run()
        except OSError as exc:
            raise LogReadError(f"{name}: read error: {exc.strerror or exc}") from None
        except MemoryError:
            raise LogReadError(f"{name}: not enough memory to read the log") from None
