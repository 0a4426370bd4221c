"""The figure an engineer looks at, in the style of the paper's Fig. 7.

Four panel rows over the experiment time t: (a) desired and actual y, (b) the error
‖p − p_d‖ on a log scale, (c) the joint torques the law commanded with their ±limits
(eq. 30) and the torque the drives report (TPDO1, decoded with the drives metadata), (d) κ
of eq. 31. Abnormal windows (torque cut, contact, jump) are shaded. One column per log
(``--compare``: small multiples with shared axes, so one noisy setting does not hide the
others), headed by the log's settings (K, B, L, H of the logged ``controller``; the file
name only when the log has none). Each row's legend sits to the right of the last column,
outside the data, and names everything drawn: the shaded windows and the limit lines too.

matplotlib is the optional extra ``plot`` (``pip install 'psmc-hil[plot]'``); it is
imported only when a plot is asked for, with the non-interactive Agg canvas (no display,
no pyplot global state). The file's suffix chooses the format (png, pdf, svg, ...).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from psmc_hil.errors import HilError
from psmc_hil.replay.analysis import Summary, logged_config, section
from psmc_hil.replay.units import UnitsError, decode_joints, drive_constants

#: Smallest error drawn on the log axis [m] (an exact zero has no logarithm).
ERROR_FLOOR = 1e-7
#: Resolution of a plot when none is given [dots per inch].
DEFAULT_DPI = 150
#: The gains named in a column's title, in this order (``controller`` of the config), with
#: their units.
SETTINGS = (("K", "N/m"), ("B", "N s/m"), ("L", "N/(m s)"), ("H", "s"))
_STYLES = ("-", "--", ":", "-.")
#: Per row: the legend's title, the y label.
_ROWS = (
    ("(a) desired and actual y", "y [m]"),
    ("(b) position error", "|p - p_d| [m]"),
    ("(c) joint torques (eq. 30)", "tau [N m]"),
    ("(d) kappa (eq. 31)", "kappa"),
)
_BAND_COLORS = {"torque_cut": "0.88", "jump": "#f3d9b1", "contact": "#cfe3f3"}


class PlotUnavailableError(HilError, ImportError):
    """matplotlib is not installed."""


def write_plot(
    runs: Sequence[tuple[str, Any, Summary]],
    out: str | Path,
    *,
    dpi: int = DEFAULT_DPI,
    named: bool = False,
) -> None:
    """Draw the Fig. 7-style figure of one or more logs into an image file.

    :param runs: (label, ``LogData``, its :class:`Summary`) per log, one column each.
    :param out: output path; its suffix is the format.
    :param dpi: resolution [dots per inch].
    :param named: the labels are names worth showing (Table I's "A"), not file names:
        each column title starts with its label.
    :raises PlotUnavailableError: matplotlib is not installed.
    :raises OSError: the file cannot be written.
    """
    build_figure(runs, named=named).savefig(str(out), dpi=dpi)


def settings_label(metadata: Mapping[str, Mapping[str, str]], fallback: str) -> str:
    """``K 80000 N/m, B 300 N s/m, L 0 N/(m s), H 0.00375 s`` from the logged
    ``controller``, else ``fallback``."""
    controller = section(logged_config(metadata), "controller")
    parts = [
        f"{name} {controller[name]:g} {unit}"
        for name, unit in SETTINGS
        if isinstance(controller.get(name), int | float)
    ]
    return ", ".join(parts) if parts else fallback


def build_figure(runs: Sequence[tuple[str, Any, Summary]], *, named: bool = False) -> Any:
    """The ``matplotlib.figure.Figure`` of :func:`write_plot` (Agg canvas attached).

    :raises PlotUnavailableError: matplotlib is not installed.
    """
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        raise PlotUnavailableError(
            "--plot needs matplotlib: pip install 'psmc-hil[plot]'"
        ) from None
    columns = max(len(runs), 1)
    figure = Figure(figsize=(4.2 * columns + 3.2, 10.0), layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.subplots(4, columns, sharex=True, sharey="row", squeeze=False)
    legends: list[dict[str, Any]] = [{} for _ in range(4)]
    titles = [settings_label(log.metadata, label) for label, log, _ in runs]
    for k, (label, log, summary) in enumerate(runs):
        column = [axes[row][k] for row in range(4)]
        _draw_run(column, log, summary)
        title = titles[k]
        if (named or titles.count(title) > 1) and title != label:
            title = f"{label}: {title}"  # or the same settings twice: the file tells them apart
        column[0].set_title(title, fontsize="medium")
        for row, ax in enumerate(column):
            for handle, text in zip(*ax.get_legend_handles_labels(), strict=True):
                legends[row].setdefault(text, handle)
    for row, (title, ylabel) in enumerate(_ROWS):
        axes[row][0].set_ylabel(ylabel)
        for ax in axes[row]:
            ax.grid(True, lw=0.3)
        if legends[row]:
            axes[row][-1].legend(
                list(legends[row].values()),
                list(legends[row].keys()),
                loc="upper left",
                bbox_to_anchor=(1.03, 1.0),
                borderaxespad=0.0,
                fontsize="x-small",
                title=title,
                title_fontsize="small",
                alignment="left",
            )
    for ax in axes[3]:
        ax.set_xlabel("t [s]")
        ax.set_ylim(-0.05, 1.05)
    return figure


def _draw_run(column: list[Any], log: Any, summary: Summary) -> None:
    """One log's four panels."""
    ax_y, ax_e, ax_tau, ax_k = column
    states = log.states
    t = np.asarray(states["t"], dtype=np.float64)
    p = np.asarray(states["p"], dtype=np.float64)
    p_d = np.asarray(states["p_d"], dtype=np.float64)
    for event in summary.events:
        name = event.kind.replace("_", " ")
        color = _BAND_COLORS.get(event.kind, "0.9")
        for ax in column:
            ax.axvspan(
                event.start,
                max(event.end, event.start + 1e-3),
                color=color,
                zorder=0,
                label=f"{name} (shaded)",
            )
    if p_d.ndim == 2 and p_d.shape[1] > 1:
        ax_y.plot(t, p_d[:, 1], color="0.6", lw=2.0, label="desired y")
    if p.ndim == 2 and p.shape[1] > 1:
        ax_y.plot(t, p[:, 1], color="C0", lw=1.0, label="actual y")
    error = np.linalg.norm(p_d - p, axis=1) if p.size else np.zeros(0)
    ax_e.semilogy(t, np.maximum(error, ERROR_FLOOR), color="C0", lw=1.0, label="|p - p_d|")
    ax_e.axhline(summary.tolerance, color="0.4", ls=":", lw=0.8, label="recovery tolerance")
    tau = np.asarray(states["tau"], dtype=np.float64)
    names = [_joint(summary, j) for j in range(tau.shape[1] if tau.ndim == 2 else 0)]
    for j, name in enumerate(names):
        ax_tau.plot(
            t, tau[:, j], color=f"C{j}", ls="-", lw=1.0, label=f"{name} commanded (law)"
        )
    _actual_torques(ax_tau, log, summary, names)
    _limits(ax_tau, summary, names)
    ax_k.plot(t, np.asarray(states["kappa"], dtype=np.float64), color="C0", lw=1.0, label="kappa")


def _joint(summary: Summary, j: int) -> str:
    """``tau1 (left)``, or ``tau1`` without a name."""
    name = summary.torques[j].name if j < len(summary.torques) else ""
    return f"tau{j + 1} ({name})" if name else f"tau{j + 1}"


def _actual_torques(ax: Any, log: Any, summary: Summary, names: list[str]) -> None:
    """The torque actual of each drive's TPDO1, in N·m from the drives metadata (thin grey):
    what the joints really got, e.g. nothing during a torque cut."""
    try:
        constants = {c.node_id: c for c in drive_constants(log.metadata)}
    except UnitsError:
        return
    stamp = np.asarray(log.states["stamp_ns"], dtype=np.int64)
    t = np.asarray(log.states["t"], dtype=np.float64)
    if stamp.size < 2:
        return
    # Log time → experiment time: both advance one period per cycle.
    step_ns = (stamp[-1] - stamp[0]) / (stamp.size - 1)
    scale = (t[-1] - t[0]) / (stamp[-1] - stamp[0]) if stamp[-1] > stamp[0] else 0.0
    order = [constants[q.node_id] for q in summary.torques if q.node_id in constants]
    for j, series in enumerate(decode_joints(log.frames_rx, log.frames_tx, order)):
        inside = (series.t_fb_ns >= stamp[0]) & (series.t_fb_ns < stamp[-1] + step_ns)
        name = names[j] if j < len(names) else f"tau{j + 1}"
        ax.plot(
            t[0] + (series.t_fb_ns[inside] - stamp[0]) * scale,
            series.tau_actual[inside],
            color="0.3",
            ls=_STYLES[(j + 1) % len(_STYLES)],
            lw=0.6,
            label=f"{name} actual (TPDO1)",
        )


def _limits(ax: Any, summary: Summary, names: list[str]) -> None:
    """The ±limit of each joint (eq. 30), dashed; one black pair for joints that share it,
    else a pair in each joint's colour."""
    limits = [(j, t.limit) for j, t in enumerate(summary.torques) if math.isfinite(t.limit)]
    if not limits:
        return
    shared = len({limit for _, limit in limits}) == 1 and len(limits) > 1
    for j, limit in limits[:1] if shared else limits:
        name = "every joint" if shared else names[j] if j < len(names) else f"tau{j + 1}"
        for sign in (1.0, -1.0):
            ax.axhline(
                sign * limit,
                color="k" if shared else f"C{j}",
                ls="--",
                lw=0.8,
                label=f"±limit {limit:g} N m ({name})",
            )
