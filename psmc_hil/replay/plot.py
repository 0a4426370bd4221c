"""The figure an engineer looks at, in the style of the paper's Fig. 7.

Four panels over the experiment time t: (a) desired and actual y, (b) the
error ‖p − p_d‖ on a log scale, (c) the joint torques the law commanded with
their limits (eq. 30) and, for a single log, the torque the drives report
(TPDO1, decoded with the drives metadata), (d) κ of eq. 31. Abnormal windows
(torque cut, contact, jump) are shaded. Several logs overlay in one figure, one
colour per log; the desired y of the first log is drawn once, in grey, as in
Fig. 7.

matplotlib is the optional extra ``plot`` (``pip install 'psmc-hil[plot]'``);
it is imported only when a plot is asked for, with the non-interactive Agg
canvas (no display, no pyplot global state).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from psmc_hil.errors import HilError
from psmc_hil.replay.analysis import Summary
from psmc_hil.replay.units import UnitsError, decode_joints, drive_constants

#: Smallest error drawn on the log axis [m] (an exact zero has no logarithm).
ERROR_FLOOR = 1e-7


class PlotUnavailableError(HilError, ImportError):
    """matplotlib is not installed."""


def write_plot(runs: Sequence[tuple[str, Any, Summary]], out: str | Path) -> None:
    """Draw the Fig. 7-style figure of one or more logs into a PNG.

    :param runs: (label, ``LogData``, its :class:`Summary`) per log, overlaid in this order.
    :param out: output path of the PNG.
    :raises PlotUnavailableError: matplotlib is not installed.
    :raises OSError: the file cannot be written.
    """
    build_figure(runs).savefig(str(out), dpi=100)


def build_figure(runs: Sequence[tuple[str, Any, Summary]]) -> Any:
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
    figure = Figure(figsize=(9.0, 10.0), layout="constrained")
    FigureCanvasAgg(figure)
    ax_y, ax_e, ax_tau, ax_k = figure.subplots(4, 1, sharex=True)
    colors = [f"C{i}" for i in range(10)]
    for k, (label, log, summary) in enumerate(runs):
        color = colors[k % len(colors)]
        states = log.states
        t = np.asarray(states["t"], dtype=np.float64)
        p = np.asarray(states["p"], dtype=np.float64)
        p_d = np.asarray(states["p_d"], dtype=np.float64)
        if k == 0 and p_d.ndim == 2 and p_d.shape[1] > 1:
            ax_y.plot(t, p_d[:, 1], color="0.6", lw=2.0, label="desired")
        if p.ndim == 2 and p.shape[1] > 1:
            ax_y.plot(t, p[:, 1], color=color, lw=1.0, label=label)
        error = np.linalg.norm(p_d - p, axis=1) if p.size else np.zeros(0)
        ax_e.semilogy(t, np.maximum(error, ERROR_FLOOR), color=color, lw=1.0, label=label)
        tau = np.asarray(states["tau"], dtype=np.float64)
        styles = ["-", "--", ":", "-."]
        for j in range(tau.shape[1] if tau.ndim == 2 else 0):
            style = styles[j % len(styles)]
            ax_tau.plot(t, tau[:, j], color=color, ls=style, lw=1.0, label=f"{label} tau{j + 1}")
        ax_k.plot(
            t, np.asarray(states["kappa"], dtype=np.float64), color=color, lw=1.0, label=label
        )
        if len(runs) == 1:
            _actual_torques(ax_tau, log, summary)
        if k == 0:
            _limits(ax_tau, summary)
            for event in summary.events:
                for ax in (ax_y, ax_e, ax_tau, ax_k):
                    ax.axvspan(
                        event.start, max(event.end, event.start + 1e-3), color="0.9", zorder=0
                    )
            ax_e.axhline(summary.tolerance, color="0.4", ls=":", lw=0.8, label="tolerance")
    ax_y.set_ylabel("y [m]")
    ax_y.set_title("(a) desired and actual y")
    ax_e.set_ylabel("|p - p_d| [m]")
    ax_e.set_title("(b) position error")
    ax_tau.set_ylabel("tau [N m]")
    ax_tau.set_title("(c) joint torques commanded by the law, and their limits (eq. 30)")
    ax_k.set_ylabel("kappa")
    ax_k.set_title("(d) kappa (eq. 31)")
    ax_k.set_xlabel("t [s]")
    ax_k.set_ylim(-0.05, 1.05)
    for ax in (ax_y, ax_e, ax_tau, ax_k):
        ax.grid(True, lw=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper right", fontsize="x-small")
    return figure


def _actual_torques(ax: Any, log: Any, summary: Summary) -> None:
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
    styles = ["-", "--", ":", "-."]
    for j, series in enumerate(decode_joints(log.frames_rx, log.frames_tx, order)):
        inside = (series.t_fb_ns >= stamp[0]) & (series.t_fb_ns < stamp[-1] + step_ns)
        ax.plot(
            t[0] + (series.t_fb_ns[inside] - stamp[0]) * scale,
            series.tau_actual[inside],
            color="0.45",
            ls=styles[j % len(styles)],
            lw=0.6,
            label=f"actual tau{j + 1} (TPDO1)",
        )


def _limits(ax: Any, summary: Summary) -> None:
    for torque in summary.torques:
        if math.isfinite(torque.limit):
            for sign in (1.0, -1.0):
                ax.axhline(sign * torque.limit, color="k", ls="--", lw=0.7)
