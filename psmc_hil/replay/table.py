"""Render summaries as a text table (one column per log) or as JSON.

The text table is for people: engineering units (mm, ms, %), one row per
figure, one column per log, so ``--compare A.mcap B.mcap`` reads across.
The JSON is for programs: SI units (m, s, m/s, N·m, fractions), the field
names of :mod:`psmc_hil.replay.analysis`, NaN written as ``null``.

JSON layout (``SCHEMA``)::

    {"schema": "psmc_hil.replay.summary/1", "file": str, "read_report": str,
     "duration": s, "cycles": int, "period": s, "deadline_missed": int,
     "flags": {name: cycles},
     "bus": {"bitrate", "frames", "mean", "peak", "window"},
     "torques": [{"joint", "node_id", "name", "max_abs", "max_abs_cmd", "limit", "ratio"}],
     "kappa": {"min", "mean", "saturated_fraction"},
     "tracking": {"rms", "max", "cycles"},
     "timing": {"lateness_p99_us", "lateness_max_us", "compute_p50_us",
                "compute_p99_us", "compute_max_us"},
     "events": [{"kind", "start", "end", "source", "error_at_end", "overshoot",
                 "overshoot_y", "recovery_time", "peak_speed"}],
     "rest": {"start", "end", "mean", "max"} | null,
     "tolerance": m, "log_events": {level: count}, "first_error": str | null,
     "stop_reason": str | null,
     "lost": {"complete", "truncated", "chunks", "bytes", "bytes_at_unknown_time",
              "spans": [[start, end], ...] (experiment time, s),
              "messages_missing": {topic: count}},
     "verify": {"ok", "max_deviation", "tolerance", "checked", "skipped", "resets",
                "deviations": {output: {"max_abs", "cycle"}}}}
                                         (with --verify; a NaN/inf deviation is null)

``--compare`` prints ``{"schema": ..., "logs": [one object per log]}``.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from typing import Any

from psmc_hil.replay.analysis import AbnormalEvent, Summary
from psmc_hil.replay.logdata import LogData, ReadReport, time_text
from psmc_hil.replay.verify import VerifyResult

SCHEMA = "psmc_hil.replay.summary/1"


@dataclass(frozen=True)
class LabelledSummary:
    """A summary with the name of its log and the reader's recovery line.

    :param label: column heading (the file name).
    :param summary: the metrics.
    :param read_report: the reader's one-line account of what it read.
    :param verify: the ``--verify`` result, if asked for.
    :param report: the reader's report (what was lost: the ``lost`` rows and JSON object).
    """

    label: str
    summary: Summary
    read_report: str = ""
    verify: VerifyResult | None = None
    report: ReadReport | None = None

    @classmethod
    def of(cls, label: str, log: LogData, summary: Summary) -> LabelledSummary:
        """The summary of ``log`` under ``label``, with what its reader reported."""
        return cls(label, summary, log.report.describe(), report=log.report)


def lost_to_dict(report: ReadReport) -> dict[str, Any]:
    """What the reader could not read, for JSON (layout ``lost`` in the module doc)."""
    return {
        "complete": report.complete,
        "truncated": report.truncated,
        "chunks": report.chunks_bad,
        "bytes": report.bytes_lost,
        "bytes_at_unknown_time": report.lost_unplaced,
        "spans": [[a, b] for a, b in report.lost_spans],
        "messages_missing": report.messages_missing,
    }


def summary_to_dict(item: LabelledSummary) -> dict[str, Any]:
    """One log's summary as a JSON-ready dict (layout in the module doc)."""
    body = _clean(dataclasses.asdict(item.summary))
    for joint, torque in zip(body["torques"], item.summary.torques, strict=True):
        joint["ratio"] = _finite(torque.ratio)
    doc = {"schema": SCHEMA, "file": item.label, "read_report": item.read_report, **body}
    if item.report is not None:
        doc["lost"] = _clean(lost_to_dict(item.report))
    if item.verify is not None:
        v = item.verify
        doc["verify"] = _clean(
            {
                "ok": v.ok,
                "max_deviation": v.max_deviation,
                "tolerance": v.tolerance,
                "checked": v.checked,
                "skipped": v.skipped,
                "resets": v.resets,
                "deviations": {
                    name: {"max_abs": d.max_abs, "cycle": d.cycle}
                    for name, d in v.deviations.items()
                },
            }
        )
    return doc


def to_json(items: Sequence[LabelledSummary]) -> str:
    """JSON text: one object for one log, ``{"schema", "logs": [...]}`` for several."""
    if len(items) == 1:
        return json.dumps(summary_to_dict(items[0]), indent=2)
    logs = [summary_to_dict(item) for item in items]
    for log in logs:
        del log["schema"]
    return json.dumps({"schema": SCHEMA, "logs": logs}, indent=2)


def _clean(value: Any) -> Any:
    if isinstance(value, float):
        return _finite(value)
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_clean(v) for v in value]
    return value


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None


def render_table(items: Sequence[LabelledSummary]) -> str:
    """The summary table, one column per log.

    :param items: the logs, in column order.
    :returns: the table text, ending with a newline.
    """
    rows = _rows([item.summary for item in items]) + _lost_rows(items)
    header = ["", *(item.label for item in items)]
    widths = [max(len(r[c]) for r in [header, *rows]) for c in range(len(header))]
    lines = []
    for k, row in enumerate([header, *rows]):
        cells = [row[0].ljust(widths[0])] + [
            cell.rjust(w) for cell, w in zip(row[1:], widths[1:], strict=True)
        ]
        lines.append("  ".join(cells).rstrip())
        if k == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines) + "\n"


Row = list[str]


def _rows(summaries: Sequence[Summary]) -> list[Row]:
    def row(label: str, cell: Callable[[Summary], str]) -> Row:
        return [label, *(cell(s) for s in summaries)]

    rows = [
        row("duration [s]", lambda s: f"{s.duration:.3f}"),
        row("cycles", lambda s: str(s.cycles)),
        row("period [ms]", lambda s: _num(s.period * 1e3, 3)),
        row("missed deadlines", lambda s: str(s.deadline_missed)),
    ]
    flag_names = sorted({name for s in summaries for name in s.flags})
    rows += [row(f"cycles {name}", partial(_flag, name=name)) for name in flag_names]
    rows += [
        row("bus load mean / peak [%]", lambda s: f"{_pct(s.bus.mean)} / {_pct(s.bus.peak)}"),
        row(
            "lateness p99 / max [us]",
            lambda s: f"{_num(s.timing.lateness_p99_us, 1)} / {_num(s.timing.lateness_max_us, 1)}",
        ),
        row(
            "compute p50 / p99 [us]",
            lambda s: f"{_num(s.timing.compute_p50_us, 1)} / {_num(s.timing.compute_p99_us, 1)}",
        ),
    ]
    joints = max((len(s.torques) for s in summaries), default=0)
    for j in range(joints):
        name = _joint_name(summaries, j)
        rows.append(row(f"max |{name}| / limit [N*m]", partial(_torque, j=j)))
        rows.append(row(f"max |{name}| sent [N*m]", partial(_torque_cmd, j=j)))
    rows += [
        row("kappa min / mean", lambda s: f"{_num(s.kappa.min, 3)} / {_num(s.kappa.mean, 3)}"),
        row("kappa < 1 [% cycles]", lambda s: _pct(s.kappa.saturated_fraction)),
        row("tracking RMS / max [mm]", lambda s: f"{_mm(s.tracking.rms)} / {_mm(s.tracking.max)}"),
        row("normal cycles", lambda s: str(s.tracking.cycles)),
    ]
    count = max((len(s.events) for s in summaries), default=0)
    for k in range(count):
        rows += _event_rows(summaries, k)
    rows += [
        row(
            "rest error mean / max [mm]",
            lambda s: f"{_mm(s.rest.mean)} / {_mm(s.rest.max)}" if s.rest else "-",
        ),
        row("rest window [s]", lambda s: f"{s.rest.start:.2f}-{s.rest.end:.2f}" if s.rest else "-"),
        row(
            "log events warn / error",
            lambda s: f"{_level(s, 'warn')} / {_level(s, 'error') + _level(s, 'fatal')}",
        ),
    ]
    if any(s.first_error for s in summaries):
        rows.append(row("first error", lambda s: s.first_error or "-"))
    if any(s.stop_reason for s in summaries):
        rows.append(row("safe stop", lambda s: s.stop_reason or "-"))
    return rows


def _joint_name(summaries: Sequence[Summary], j: int) -> str:
    """``tau1 (left)``: the torque's index and the joint's name where the logs agree on it."""
    names = {s.torques[j].name for s in summaries if j < len(s.torques)}
    name = names.pop() if len(names) == 1 else ""
    return f"tau{j + 1} ({name})" if name else f"tau{j + 1}"


def _lost_rows(items: Sequence[LabelledSummary]) -> list[Row]:
    """Rows saying what could not be read, when anything could not."""
    reports = [item.report for item in items]
    if all(r is None or r.complete for r in reports):
        return []

    def cells(cell: Callable[[ReadReport], str]) -> list[str]:
        return [cell(r) if r is not None and not r.complete else "-" for r in reports]

    def chunks(r: ReadReport) -> str:
        return f"{r.chunks_bad} / {r.bytes_lost / 1000:.1f}"

    def spans(r: ReadReport) -> str:
        known = ", ".join(f"{time_text(a)}-{time_text(b)}" for a, b in r.lost_spans)
        if r.truncated:
            known = f"{known}, the end" if known else "the end"
        elif r.lost_unplaced:
            known = f"{known}, unknown" if known else "unknown"
        return known or "-"

    def missing(r: ReadReport) -> str:
        found = r.messages_missing
        return ", ".join(f"{n} {topic}" for topic, n in found.items()) if found else "-"

    return [
        ["LOST chunks / kB", *cells(chunks)],
        ["LOST at t [s]", *cells(spans)],
        ["LOST messages", *cells(missing)],
    ]


def _event_rows(summaries: Sequence[Summary], k: int) -> list[Row]:
    def cell(s: Summary, fmt: Callable[[AbnormalEvent], str]) -> str:
        return fmt(s.events[k]) if k < len(s.events) else "-"

    tol = summaries[0].tolerance
    fields: list[tuple[str, Callable[[AbnormalEvent], str]]] = [
        (f"event {k + 1} [s]", lambda e: f"{e.kind} {e.start:.3f}-{e.end:.3f}"),
        ("  error at end [mm]", lambda e: _mm(e.error_at_end)),
        ("  overshoot [mm]", lambda e: _mm(e.overshoot)),
        ("  overshoot y [mm]", lambda e: _mm(e.overshoot_y)),
        (
            f"  recovery to {tol * 1e3:g} mm [s]",
            lambda e: "never" if e.recovery_time is None else f"{e.recovery_time:.3f}",
        ),
        ("  peak speed [m/s]", lambda e: _num(e.peak_speed, 3)),
    ]
    return [[label, *(cell(s, fmt) for s in summaries)] for label, fmt in fields]


def _flag(s: Summary, name: str) -> str:
    return str(s.flags.get(name, 0))


def _torque(s: Summary, j: int) -> str:
    if j >= len(s.torques):
        return "-"
    t = s.torques[j]
    if not math.isfinite(t.limit):
        return f"{_num(t.max_abs, 2)} / ?"
    return f"{_num(t.max_abs, 2)} / {t.limit:.2f} ({_pct(t.ratio)} %)"


def _torque_cmd(s: Summary, j: int) -> str:
    return _num(s.torques[j].max_abs_cmd, 2) if j < len(s.torques) else "-"


def _level(s: Summary, name: str) -> int:
    return s.log_events.get(name, 0)


def _num(value: float, digits: int) -> str:
    return f"{value:.{digits}f}" if math.isfinite(value) else "-"


def _mm(value: float) -> str:
    return _num(value * 1e3, 3)


def _pct(value: float) -> str:
    return _num(value * 100.0, 1)
