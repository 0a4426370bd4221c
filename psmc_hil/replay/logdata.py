"""The result of reading a gateway log: numpy rows, events, metadata, and a report.

Arrays (one row per message, in file order):

- ``LogData.states``: structured, dtype :func:`state_dtype` (n, m): ``cycle``, ``t``,
  ``stamp_ns`` (the log time), ``q`` (N×m), ``p`` (N×n), ``v``, ``p_d``, ``v_d``,
  ``f_star``, ``f``, ``tau_star``, ``tau``, ``kappa``, ``a``, ``da``, ``statusword``,
  ``position_raw``, ``torque_actual_raw``, ``torque_cmd_raw``, ``lateness_ns``,
  ``compute_ns``, ``feedback_ns``, ``flags``; units in ``psmc_hil.log.schemas``.
- ``LogData.frames_rx`` / ``frames_tx``: dtype :data:`FRAME_DTYPE`: ``t_ns``, ``id``,
  ``is_rtr``, ``is_extended``, ``is_error``, ``dlc``, ``data`` (N×8).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Final, NamedTuple

import numpy as np

from psmc_hil.errors import HilError
from psmc_hil.log import schemas
from psmc_hil.log.cdr import cycle_state_layout

#: Problems listed verbatim in the report; more are only counted.
_MAX_PROBLEMS: Final = 20

#: dtype of ``LogData.frames_rx`` / ``frames_tx``.
FRAME_DTYPE: Final = np.dtype(
    [
        ("t_ns", "<i8"),
        ("id", "<u4"),
        ("is_rtr", "?"),
        ("is_extended", "?"),
        ("is_error", "?"),
        ("dlc", "u1"),
        ("data", "u1", (8,)),
    ]
)


@functools.lru_cache(maxsize=16)
def state_dtype(n: int, m: int) -> np.dtype[Any]:
    """dtype of ``LogData.states`` for n Cartesian dimensions and m joints.

    The fields sit at the offsets they have in the CDR message, counted from ``cycle``
    (the same for every frame_id: ``cycle`` is 8-aligned), with ``stamp_ns`` after the
    last one; the gaps hold the message's sequence lengths and padding. So the reader
    copies each message's data with one block copy instead of one copy per field, about
    six times faster, for 40 % more memory than a packed dtype (n = m = 2).
    """
    layout = cycle_state_layout(max(n, 1), max(m, 1), "")
    offsets = {f.name: f.offset for f in layout.fields}
    base = offsets["cycle"]
    size = layout.cdr_size - base
    names: list[str] = []
    formats: list[Any] = []
    where: list[int] = []
    for name, typ, kind, _unit in schemas.CYCLE_STATE_FIELDS:
        count = {"1": 0, "n": n, "m": m}[kind]
        names.append(name)
        formats.append(_NP_TYPES[typ] if kind == "1" else (_NP_TYPES[typ], (count,)))
        where.append(offsets[name] - base)
        if name == "t":
            names.append("stamp_ns")
            formats.append("<i8")
            where.append(size)
    return np.dtype({"names": names, "formats": formats, "offsets": where, "itemsize": size + 8})


_NP_TYPES: Final = {
    "uint64": "<u8",
    "float64": "<f8",
    "uint16": "<u2",
    "int32": "<i4",
    "int16": "<i2",
    "int64": "<i8",
    "uint32": "<u4",
}


class LogReadError(HilError, ValueError):
    """The log cannot be read at all. ``str()`` is one line naming the file."""


class Event(NamedTuple):
    """One ``/events`` message: time (ns), level (``LogLevel``), source name, text."""

    t_ns: int
    level: int
    name: str
    msg: str


@dataclass
class ReadReport:
    """How much of the file was read, and what was wrong with the rest.

    :param bytes_total: file size, bytes. :param bytes_read: bytes in intact records.
    :param chunks_ok: chunks read. :param chunks_bad: chunks skipped as damaged (CRC,
        decompression, record structure). :param chunks_skipped: chunks not read for
        another reason (a codec that is not installed).
    :param messages: decoded messages per topic.
    :param bad_messages: messages that did not fit their schema, skipped.
    :param unknown: topic → schema name of the channels that are not the gateway's.
    :param truncated: the file ends before its footer (a killed run).
    :param summary_present: the summary section is intact.
    :param expected_messages: per topic, from the summary's statistics (when present).
    :param problems: one line per problem (the first few).
    """

    bytes_total: int = 0
    bytes_read: int = 0
    chunks_ok: int = 0
    chunks_bad: int = 0
    chunks_skipped: int = 0
    messages: dict[str, int] = field(default_factory=dict)
    bad_messages: int = 0
    unknown: dict[str, str] = field(default_factory=dict)
    truncated: bool = False
    summary_present: bool = False
    expected_messages: dict[str, int] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)
    #: recovered seconds of states (count × median period).
    recovered_s: float = 0.0
    #: seconds the run lasted as far as the file tells (summary, chunk headers).
    total_s: float = 0.0
    #: total_s is the planned duration of a truncated run (``psmc_hil.run`` ``duration``).
    total_is_planned: bool = False

    @property
    def complete(self) -> bool:
        """Nothing is missing: not truncated, no bad chunk or message."""
        return not (self.truncated or self.chunks_bad or self.chunks_skipped or self.bad_messages)

    def problem(self, text: str) -> None:
        """Record one problem line (kept up to a limit)."""
        if len(self.problems) < _MAX_PROBLEMS:
            self.problems.append(text)

    def describe(self) -> str:
        """One line, e.g. ``recovered 8.6 s of 9.0 s (95 %), 1 bad chunk skipped``."""
        if self.total_s > 0:
            share = 100.0 * min(self.recovered_s / self.total_s, 1.0)
            planned = " planned" if self.total_is_planned else ""
            head = f"of {self.total_s:.1f} s{planned} ({share:.0f} %)"
        else:
            head = ""
        verb = "read" if self.complete else "recovered"
        parts = [f"{verb} {self.recovered_s:.1f} s {head}".rstrip()]
        if self.chunks_bad:
            parts.append(f"{self.chunks_bad} bad chunk{'s' * (self.chunks_bad != 1)} skipped")
        if self.chunks_skipped:
            parts.append(f"{self.chunks_skipped} chunks with a codec not installed")
        if self.bad_messages:
            parts.append(f"{self.bad_messages} malformed messages skipped")
        if self.truncated:
            parts.append("file truncated (no summary): the end of the run is missing")
        if self.unknown:
            parts.append(f"{len(self.unknown)} unknown channels ignored")
        return ", ".join(parts)


@dataclass
class LogData:
    """The arrays of one log (module docstring) and its :class:`ReadReport`."""

    states: np.ndarray[Any, Any]
    frames_rx: np.ndarray[Any, Any]
    frames_tx: np.ndarray[Any, Any]
    events: list[Event]
    metadata: dict[str, dict[str, str]]
    report: ReadReport
    path: str = ""

    @property
    def n(self) -> int:
        """Cartesian dimensions of the states."""
        return int(self.states.dtype["p"].shape[0])

    @property
    def m(self) -> int:
        """Joints of the states."""
        return int(self.states.dtype["q"].shape[0])


#: ``progress(bytes_done, bytes_total)``.
Progress = Callable[[int, int], None]
