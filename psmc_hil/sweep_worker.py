"""One point of a sweep on a worker: run it, check its safety invariants, flatten its row.

Runs in the worker process (a pool process or a Dask worker); it gets the point's resolved
YAML and the output folder, nothing else, and returns plain values (picklable).

Row (``results.parquet``, DESIGN.md "Scripting and sweeps"): ``run``, each swept key by its
dotted path, ``seed``, ``exit_code``, ``trip``, ``error``, the safety columns, and every number
of the run's ``replay --json`` summary as ``summary.<dotted key>`` (list items by index:
``summary.torques.0.ratio``, ``summary.events.0.overshoot``; ``null`` → NaN).

Safety columns:

- ``peak_tau_ratio``: the largest max |τ_i| / limit_i of any joint, sent or computed (eq. 30);
- ``torque_within_limit``: ``peak_tau_ratio`` ≤ 1 (+1e-9): no joint torque beyond its limit;
- ``safe_stop``: ``none`` (ran to its end or stopped on request), ``watchdog`` (a watchdog
  tripped; which in ``trip``), ``bring_up`` (bring-up failed), ``error`` (an error escaped
  the gateway; the line in ``error``);
- ``stop_consistent``: exit 3 exactly when the log holds a FATAL event (a safe stop is never
  silent, and never reported without one).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from psmc_hil.sweep_plan import Point

#: Tolerance of ``torque_within_limit`` (relative; the law's limit is exact, eq. 30).
TORQUE_TOLERANCE = 1e-9


def run_point(point: Point, runs_dir: str) -> dict[str, Any]:
    """Run ``point`` on the lockstep rig, its log at ``runs_dir/<run>.mcap``; its row."""
    from psmc_hil.api import run
    from psmc_hil.config import parse_config

    config = parse_config(point.config_yaml, source_name=f"sweep-{point.run}.yaml")
    out = Path(runs_dir) / f"{point.run}.mcap"
    # force: a point rerun after its worker died writes over its own partial log (the sweep
    # refused a DIR that was not empty, so nothing else is there)
    result = run(config, out=out, log_frames=point.log_frames, force=True)
    return make_row(point, result.exit_code, result.trip, result.error, result.summary)


def make_row(
    point: Point, exit_code: int, trip: str, error: str, summary: dict[str, Any]
) -> dict[str, Any]:
    """The results row of one finished run (module docstring)."""
    row: dict[str, Any] = {"run": point.run}
    row.update(dict(point.settings))
    row.update({"seed": point.seed, "exit_code": exit_code, "trip": trip, "error": error})
    row.update(safety(exit_code, trip, error, summary))
    row.update(flatten(summary, "summary"))
    return row


def safety(exit_code: int, trip: str, error: str, summary: dict[str, Any]) -> dict[str, Any]:
    """The safety columns (module docstring)."""
    ratios: list[float] = []
    for torque in summary.get("torques") or []:
        limit = torque.get("limit")
        peaks = [torque.get("max_abs"), torque.get("max_abs_cmd")]
        if isinstance(limit, int | float) and limit > 0:
            ratios.extend(abs(p) / limit for p in peaks if isinstance(p, int | float))
    peak = max(ratios) if ratios else math.nan
    if exit_code == 0:
        kind = "none"
    elif error:
        kind = "error"
    elif trip == "bring_up":
        kind = "bring_up"
    else:
        kind = "watchdog"
    fatal = bool(summary.get("stop_reason"))
    return {
        "peak_tau_ratio": peak,
        "torque_within_limit": bool(ratios) and peak <= 1.0 + TORQUE_TOLERANCE,
        "safe_stop": kind,
        "stop_consistent": (exit_code == 3) == fatal or kind == "error",
    }


#: Summary keys whose value is text or null (``replay --json`` layout): left out even when null.
TEXT_KEYS = frozenset({"file", "read_report", "first_error", "stop_reason"})


def flatten(value: Any, prefix: str) -> dict[str, float | int]:
    """Every number under ``value`` by dotted key; ``None`` (a NaN, or an absent section such
    as ``rest`` of a run too short to rest) as NaN; text and booleans are left out."""
    out: dict[str, float | int] = {}
    if isinstance(value, dict):
        for key, item in value.items():
            if key not in TEXT_KEYS:
                out.update(flatten(item, f"{prefix}.{key}"))
    elif isinstance(value, list):
        for index, item in enumerate(value):
            out.update(flatten(item, f"{prefix}.{index}"))
    elif value is None:
        out[prefix] = math.nan
    elif isinstance(value, int | float) and not isinstance(value, bool):
        out[prefix] = value
    return out
