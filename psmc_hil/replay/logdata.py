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
import math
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
    :param bytes_lost: bytes that held no readable record: damaged chunks, bytes jumped
        over after a damaged record, the cut record at the end of a truncated file.
    :param bytes_cut: the part of ``bytes_lost`` that is the record a truncation cut.
    :param lost_unplaced: the part of ``bytes_lost`` whose time is not known (no index
        entry and no readable chunk header for it), the cut end excluded.
    :param lost_spans: experiment-time spans [s] of the lost chunks whose times are known
        (from the summary's chunk index or their own header), merged.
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
    bytes_lost: int = 0
    bytes_cut: int = 0
    lost_unplaced: int = 0
    lost_spans: list[tuple[float, float]] = field(default_factory=list)

    @property
    def messages_missing(self) -> dict[str, int]:
        """Per topic, messages the summary's statistics count but the file did not give."""
        return {
            topic: expected - self.messages.get(topic, 0)
            for topic, expected in self.expected_messages.items()
            if expected > self.messages.get(topic, 0)
        }

    @property
    def damaged(self) -> bool:
        """Data lost inside the file: bad chunks or messages, bytes jumped over, messages the
        summary counts but the file lacks (a truncated end alone is a killed run)."""
        return bool(
            self.chunks_bad
            or self.bad_messages
            or self.bytes_lost > self.bytes_cut
            or self.messages_missing
        )

    @property
    def complete(self) -> bool:
        """Nothing is missing: not truncated, no bad chunk or message."""
        return not (
            self.truncated
            or self.chunks_bad
            or self.chunks_skipped
            or self.bad_messages
            or self.bytes_lost
            or self.messages_missing
        )

    def problem(self, text: str) -> None:
        """Record one problem line (kept up to a limit)."""
        if len(self.problems) < _MAX_PROBLEMS:
            self.problems.append(text)

    def describe_lost(self) -> str:
        """What could not be read, e.g. ``2 chunks, 130.2 kB unreadable, t 1.20-1.48 s;
        missing 812 of 9001 /can/rx messages`` ("" when nothing was lost)."""
        parts = []
        if self.chunks_bad:
            parts.append(f"{self.chunks_bad} chunk{'s' * (self.chunks_bad != 1)}")
        if self.bytes_lost:
            parts.append(f"{self.bytes_lost / 1000:.1f} kB unreadable")
        if self.lost_spans:
            spans = ", ".join(f"{time_text(a)} to {time_text(b)}" for a, b in self.lost_spans[:4])
            more = f" and {len(self.lost_spans) - 4} more" if len(self.lost_spans) > 4 else ""
            parts.append(f"t {spans} s{more}")
        if self.lost_unplaced:
            parts.append(f"{self.lost_unplaced / 1000:.1f} kB at an unknown time")
        text = ", ".join(parts)
        missing = self.messages_missing
        if missing:
            counts = ", ".join(
                f"{n} of {self.expected_messages[topic]} {topic}" for topic, n in missing.items()
            )
            text = f"{text}; missing {counts} messages" if text else f"missing {counts} messages"
        return text

    def describe(self) -> str:
        """One line, e.g. ``recovered 9.0 s of 9.0 s of states (100 %), 97.2 % of all
        messages, LOST 1 chunk, 18.8 kB unreadable, t 1.50 to 1.75 s; missing 750 of 9000
        /can/tx messages`` (the share of states is floored: 99.6 % is not "100 %")."""
        complete = self.complete
        if self.total_s > 0:
            share = 100.0 * min(self.recovered_s / self.total_s, 1.0)
            shown = f"{share:.0f}" if complete else f"{math.floor(share):.0f}"
            planned = " planned" if self.total_is_planned else ""
            states = "" if complete else " of states"
            head = f"of {self.total_s:.1f} s{planned}{states} ({shown} %)"
        else:
            head = ""
        verb = "read" if complete else "recovered"
        parts = [f"{verb} {self.recovered_s:.1f} s {head}".rstrip()]
        missing = self.messages_missing
        if missing:
            expected = sum(self.expected_messages.values())
            got = expected - sum(missing.values())
            parts.append(f"{math.floor(1000.0 * got / expected) / 10:.1f} % of all messages")
        lost = self.describe_lost()
        if lost:
            parts.append(f"LOST {lost}")
        if self.chunks_skipped:
            parts.append(f"{self.chunks_skipped} chunks with a codec not installed")
        if self.bad_messages:
            parts.append(f"{self.bad_messages} malformed messages skipped")
        if self.truncated:
            parts.append("file truncated (no summary): the end of the run is missing")
        if self.unknown:
            parts.append(f"{len(self.unknown)} unknown channels ignored")
        return ", ".join(parts)


def time_text(seconds: float) -> str:
    """A time in s with 2 decimals, never ``-0.00``."""
    return f"{round(seconds, 2) + 0.0:.2f}"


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
