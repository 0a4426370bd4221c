"""The summary ``psmc-hil run`` prints at the end, computed from the log it just wrote.

Every figure is read back from the MCAP file (not from the loop's memory) with the functions
``psmc-hil replay`` uses, so the summary says exactly what replay will say about the same file:
percentiles of the logged per-cycle timing (numpy's, as replay's), joints by their configured
names, times in experiment time. A figure the log cannot give is ``n/a`` with the reason,
never ``nan``. Only when the log cannot be read do the loop's own figures stand in (its
constant-memory histograms: percentiles as upper bounds, ``≤``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from psmc_hil import log_loss
from psmc_hil.log.writer import LogStats
from psmc_hil.loop import LoopResult


def _value(x: float, spec: str, unit: str, why: str) -> str:
    """``x`` formatted, or ``n/a (why)`` when the log cannot give it."""
    return f"{x:{spec}} {unit}" if math.isfinite(x) else f"n/a ({why})"


def _mm(x: float, why: str = "no cycle") -> str:
    return _value(x * 1e3, ".3f", "mm", why)


def _us(x: float) -> str:
    return _value(x, ".1f", "µs", "no cycle logged")


def _pct(x: float) -> str:
    return _value(x * 100, ".1f", "%", "fewer than 2 frames logged")


def joint_names(config: Mapping[str, Any], count: int) -> list[str]:
    """The logged configuration's ``joints[].name``, ``joint i`` where it names none."""
    joints = config.get("joints")
    entries = joints if isinstance(joints, list) else []
    names = [j.get("name") for j in entries if isinstance(j, dict)]
    return [
        str(names[i]) if i < len(names) and names[i] else f"joint {i}" for i in range(count)
    ]


def _feedback_line(states: Any) -> str:
    feedback = np.asarray(states["feedback_ns"], dtype=np.float64) / 1e3
    if feedback.size == 0:
        return f"feedback after SYNC: {_us(math.nan)}"
    p50, p99 = np.percentile(feedback, [50, 99])
    return (
        f"feedback after SYNC: p50 {_us(float(p50))}, p99 {_us(float(p99))}, "
        f"max {_us(float(feedback.max()))}"
    )


def _loop_only_lines(result: LoopResult) -> list[str]:
    """The loop's figures, for a log that cannot be read (percentiles: histogram bounds)."""
    timing = result.timing
    return [
        f"cycles: {result.cycles}   deadline misses: {timing.missed_deadlines}",
        f"wake-up lateness: {timing.lateness.summary().describe()}",
        f"feedback after SYNC: {timing.feedback.summary().describe()}",
        f"compute: {timing.compute.summary().describe()}",
    ]


def summary_lines(
    out: Path, result: LoopResult | None, stats: LogStats, medium: Any
) -> list[str]:
    """The lines of the end-of-run summary."""
    from psmc_hil.replay.analysis import logged_config, summarize
    from psmc_hil.replay.reader import LogReadError, read_log

    written = sum(stats.written.values())
    lines = [
        f"log: {out} ({written} messages, {stats.bytes / 1e6:.1f} MB, "
        f"{stats.dropped_total} dropped)"
    ]
    lines.extend(f"log error: {e}" for e in stats.errors)
    lost = log_loss.summary_line(stats)
    if lost is not None:
        lines.append(lost)
    try:
        log = read_log(out)
    except LogReadError as exc:
        lines.append(f"summary from the log unavailable: {exc}")
        return lines + ([] if result is None else _loop_only_lines(result))
    summary = summarize(log)
    names = joint_names(logged_config(log.metadata), len(summary.torques))
    if result is not None:
        ran = "" if result.cycles == summary.cycles else f" ({result.cycles} run)"
        lines.append(f"cycles: {summary.cycles}{ran}   deadline misses: {summary.deadline_missed}")
    timing = summary.timing
    lines.append(
        f"wake-up lateness: p99 {_us(timing.lateness_p99_us)}, max {_us(timing.lateness_max_us)}"
    )
    lines.append(_feedback_line(log.states))
    lines.append(
        f"compute: p50 {_us(timing.compute_p50_us)}, p99 {_us(timing.compute_p99_us)}, "
        f"max {_us(timing.compute_max_us)}"
    )
    if medium is not None:
        lines.append(
            "(lockstep: simulated bus times; computing takes none, 'compute' is the wait "
            "behind the first RPDO)"
        )
    for name, tq in zip(names, summary.torques, strict=True):
        of_limit = (
            f"of limit {tq.limit:.2f} N·m ({tq.ratio * 100:.1f} %)"
            if math.isfinite(tq.ratio)
            else "(limit n/a: not in the log's metadata)"
        )
        lines.append(f"{name}: max |τ| {_value(tq.max_abs, '.2f', 'N·m', 'no cycle')} {of_limit}")
    lines.append(
        f"tracking (normal operation): RMS {_mm(summary.tracking.rms, 'no normal cycle')}, "
        f"max {_mm(summary.tracking.max, 'no normal cycle')}"
    )
    t = np.asarray(log.states["t"], dtype=np.float64)
    for ev in summary.events:
        cut_short = bool(t.size) and t[-1] < ev.end
        why = f"the log ends at {t[-1]:.3f} s" if cut_short else "no cycle"
        recovery = (
            f"{ev.recovery_time:.3f} s"
            if ev.recovery_time is not None
            else f"n/a ({why})" if cut_short else "never"
        )
        speed = _value(ev.peak_speed, ".3f", "m/s", why)
        lines.append(
            f"{ev.kind} {ev.start:.2f} … {ev.end:.2f} s: error at end "
            f"{_mm(ev.error_at_end, why)}, overshoot after recovery {_mm(ev.overshoot, why)}, "
            f"recovery {recovery}, peak speed {speed}"
        )
    if summary.rest is not None:
        lines.append(f"rest error (t ≥ {summary.rest.start:.1f} s): mean {_mm(summary.rest.mean)}")
    bus = summary.bus
    load = (
        f"bus load (logged frames, worst-case bit times): mean {_pct(bus.mean)}, "
        f"peak (windows of ≥ {bus.window:g} s) {_pct(bus.peak)}"
    )
    if medium is not None:
        report = medium.load_report()
        load += (
            f"; the virtual bus's own count: busiest whole second "
            f"{report.peak_busy_fraction * 100:.1f} %"
        )
    lines.append(load)
    return lines
