"""The summary ``psmc-hil run`` prints at the end, computed from the log it just wrote.

Reading the figures back from the MCAP file (rather than from the loop's memory) means the
summary a user sees is exactly what ``psmc-hil replay`` will say about the same file.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from psmc_hil.log.writer import LogStats
from psmc_hil.loop import LoopResult


def _mm(x: float) -> str:
    return "n/a" if math.isnan(x) else f"{x * 1e3:.3f} mm"


def summary_lines(
    out: Path, result: LoopResult | None, stats: LogStats, medium: Any
) -> list[str]:
    """The lines of the end-of-run summary (empty figures when the log cannot be read)."""
    from psmc_hil.replay.analysis import summarize
    from psmc_hil.replay.reader import LogReadError, read_log

    written = sum(stats.written.values())
    lines = [
        f"log: {out} ({written} messages, {stats.bytes / 1e6:.1f} MB, "
        f"{stats.dropped_total} dropped)"
    ]
    lines.extend(f"log error: {e}" for e in stats.errors)
    if result is not None:
        lines.append(
            f"cycles: {result.cycles}   deadline misses: {result.timing.missed_deadlines}"
        )
        lines.append(f"wake-up lateness: {result.timing.lateness.summary().describe()}")
        lines.append(f"feedback after SYNC: {result.timing.feedback.summary().describe()}")
        lines.append(f"compute: {result.timing.compute.summary().describe()}")
        if medium is not None:
            lines.append(
                "(lockstep: simulated bus times; computing takes none, 'compute' is the wait "
                "behind the first RPDO)"
            )
    try:
        summary = summarize(read_log(out))
    except LogReadError as exc:
        lines.append(f"summary unavailable: {exc}")
        return lines
    for tq in summary.torques:
        lines.append(
            f"joint {tq.joint}: max |tau| {tq.max_abs:.2f} N·m of limit {tq.limit:.2f} N·m "
            f"({tq.ratio * 100:.1f} %)"
        )
    lines.append(
        f"tracking (normal operation): RMS {_mm(summary.tracking.rms)}, "
        f"max {_mm(summary.tracking.max)}"
    )
    for ev in summary.events:
        recovery = "never" if ev.recovery_time is None else f"{ev.recovery_time:.3f} s"
        lines.append(
            f"{ev.kind} {ev.start:.2f}-{ev.end:.2f} s: error at end {_mm(ev.error_at_end)}, "
            f"overshoot after recovery {_mm(ev.overshoot)}, recovery {recovery}, "
            f"peak speed {ev.peak_speed:.3f} m/s"
        )
    if summary.rest is not None:
        lines.append(f"rest error (t ≥ {summary.rest.start:.1f} s): mean {_mm(summary.rest.mean)}")
    load = f"bus load (logged frames): mean {summary.bus.mean * 100:.1f} %, " \
        f"peak {summary.bus.peak * 100:.1f} %"
    if medium is not None:
        report = medium.load_report()
        load += f"; measured on the virtual bus: peak {report.peak_busy_fraction * 100:.1f} %"
    lines.append(load)
    return lines


def print_run_summary(out: Path, result: LoopResult | None, stats: LogStats, medium: Any) -> None:
    """Print :func:`summary_lines` to stdout."""
    for line in summary_lines(out, result, stats, medium):
        print(f"  {line}")
