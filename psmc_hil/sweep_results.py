"""A sweep's outputs: ``results.parquet`` (one row per run) and the plot of the main metrics.

Main metrics (columns of :mod:`psmc_hil.sweep_worker`), plotted against the swept keys:
tracking RMS in normal operation (``summary.tracking.rms``), overshoot after the first
abnormal event (``summary.events.0.overshoot``), rest error (``summary.rest.mean``) and
peak |τ|/limit (``peak_tau_ratio``, eq. 30).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from psmc_hil.replay.state_table import require

#: (column, panel title, unit, scale to that unit).
METRICS: tuple[tuple[str, str, str, float], ...] = (
    ("summary.tracking.rms", "tracking RMS in normal operation", "mm", 1e3),
    ("summary.events.0.overshoot", "overshoot after the (first) abnormal event", "mm", 1e3),
    ("summary.rest.mean", "rest error, mean", "mm", 1e3),
    ("peak_tau_ratio", "peak |τ_i| / limit_i (eq. 30)", "1", 1.0),
)


def results_frame(rows: Sequence[dict[str, Any]]) -> Any:
    """The rows as a pandas DataFrame, columns in the order of DESIGN.md."""
    pd = require("pandas", "sweep")
    frame = pd.DataFrame(list(rows))
    first = [c for c in frame.columns if not c.startswith("summary.")]
    rest = sorted(c for c in frame.columns if c.startswith("summary."))
    return frame[first + rest]


def write_results(frame: Any, path: Path) -> None:
    """``results.parquet`` (pyarrow)."""
    require("pyarrow", "sweep")
    frame.to_parquet(path, index=False)


def point_label(frame: Any, keys: Sequence[str], index: int) -> str:
    """``B=300 L=0 H=0.2``: the swept values of a row, by the last part of each key."""
    return " ".join(f"{k.rsplit('.', 1)[-1]}={frame[k].iloc[index]:g}"
                    if isinstance(frame[k].iloc[index], int | float)
                    else f"{k.rsplit('.', 1)[-1]}={frame[k].iloc[index]}" for k in keys)


def write_plot(frame: Any, keys: Sequence[str], path: Path, title: str) -> None:
    """One panel per main metric. One numeric swept key: the metric against it (each seed a
    marker, the mean a line); several: one column of markers per grid point, labelled with
    its values. Safe-stopped runs are drawn as crosses."""
    require("matplotlib", "sweep")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    numeric = len(keys) == 1 and all(
        isinstance(v, int | float) and not isinstance(v, bool) for v in frame[keys[0]]
    )
    varied = [k for k in keys if frame[k].astype(str).nunique() > 1] or list(keys)
    fixed = [k for k in keys if k not in varied]
    combos = frame[varied].astype(str).agg("|".join, axis=1)
    order = list(dict.fromkeys(combos))
    labels = {c: point_label(frame, varied, list(combos).index(c)) for c in order}
    fig, axes = plt.subplots(len(METRICS), 1, figsize=(max(6.0, 0.9 * len(order) + 2), 9),
                             sharex=True, constrained_layout=True)
    for ax, (column, name, unit, scale) in zip(axes, METRICS, strict=True):
        values = frame[column] * scale if column in frame else [math.nan] * len(frame)
        x = frame[keys[0]] if numeric else [order.index(c) for c in combos]
        stopped = frame["exit_code"] != 0
        ax.plot([xi for xi, s in zip(x, stopped, strict=True) if not s],
                [v for v, s in zip(values, stopped, strict=True) if not s],
                "o", color="C0", label="run")
        if stopped.any():
            ax.plot([xi for xi, s in zip(x, stopped, strict=True) if s],
                    [v for v, s in zip(values, stopped, strict=True) if s],
                    "x", color="C3", label="safe stop / lost")
        if numeric:
            means = frame.assign(_v=values).groupby(keys[0])["_v"].mean()
            ax.plot(means.index, means.values, "-", color="C0", alpha=0.6, label="mean")
        if column == "peak_tau_ratio":
            ax.axhline(1.0, color="C3", linestyle="--", linewidth=1, label="limit")
        ax.set_title(name, fontsize=9, loc="left")
        ax.set_ylabel(unit, fontsize=8)
        ax.grid(True, alpha=0.3)
    handles: dict[str, Any] = {}
    for ax in axes:
        for handle, text in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(text, handle)
    fig.legend(list(handles.values()), list(handles), loc="outside right upper", fontsize=8)
    if numeric:
        axes[-1].set_xlabel(keys[0])
    else:
        axes[-1].set_xticks(range(len(order)), [labels[c] for c in order], rotation=30,
                            ha="right", fontsize=8)
        axes[-1].set_xlabel(", ".join(varied))
    if fixed:
        title += " (" + ", ".join(f"{point_label(frame, [k], 0)}" for k in fixed) + ")"
    fig.suptitle(title, fontsize=10)
    fig.savefig(path, dpi=120)
    plt.close(fig)
