"""Summary metrics of one run, from its MCAP log alone.

What an engineer asks of a run of the paper's experiment (Section IV, Fig. 7):
did the loop keep its deadlines, how loaded was the bus, did the commanded
torques stay inside the allowable set of eq. 30/31 (max |τ_i| against each
limit, κ of eq. 31), how well did it track in normal operation, and how did it
recover from each abnormal event (the torque cut of Section IV, a contact, a
jump of the desired position — the "abnormal events" of Section III-E)?

Definitions (error e = p_d − p, Cartesian, m; times are the logged experiment
time ``t`` in s):

- *abnormal window* of an event: [start, end]. Events come from the logged
  configuration's ``scenario.events`` (``power_cut`` → torque cut, ``wall`` and
  ``force`` → contact — a wall without ``start``/``end`` is there from the first /
  until the last cycle —, ``jump`` → jump at ``t``, start = end; events after the
  last cycle are left out) and from the flags:
  a run of cycles with DRIVES_NOT_ENABLED, or with every joint's torque actual
  zero while a torque is commanded, that starts after the drives were first
  enabled is a torque cut. A detected run that overlaps a configured event
  widens it (the recovery starts when the torque is really back).
- *recovery window*: from the event's end to the next event's start (or the
  end of the log).
- *recovery time*: time from the end until ‖e‖ ≤ tolerance and stays there
  for the rest of the recovery window; None if it never does.
- *overshoot*: the error at the end, e_end, gives the recovery direction
  u = e_end/‖e_end‖. In the recovery window the error projected on it,
  e·u, starts at ‖e_end‖ and should fall to zero; the overshoot is how far it
  goes past zero, max(0, −min e·u) [m]: how far the end effector ran past the
  desired position along the way it was recovering. ``overshoot_y`` is the
  same for the y component alone, what Fig. 7(a)/(b) shows.
- *peak speed*: max ‖v‖ from the end to the end of the recovery (or of the
  recovery window when it never recovers) [m/s].
- *normal operation*: every cycle outside the abnormal windows and their
  recoveries, with the drives enabled and no safe stop.
- *rest error*: mean ‖e‖ over the last ``rest_window`` seconds of the log, but
  only after the trajectory has ended (figure-eight: t ≥ 9Λ/8; step: t_step);
  None while it is still moving.
- *bus load*: each frame occupies the bus for its worst-case bit time, 55 + 10n
  bits for an 11-bit id (80 + 10n for a 29-bit id) with n data bytes (stuffing
  and interframe space included, :mod:`cia402.frames`); divided by the bit rate and the time:
  mean over the logged span, and peak: the busiest of the ⌊span / ``bus_window``⌋
  equal windows that tile the span (each at least ``bus_window`` long, less than
  twice), so the peak is never below the mean.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, TypeGuard

import numpy as np
import numpy.typing as npt
import yaml

from cia402.frames import (
    DATA_BYTE_BITS,
    EXTENDED_FRAME_BITS,
    MAX_DATA_LENGTH,
    STANDARD_FRAME_BITS,
)
from psmc_hil.log.schemas import CycleFlag
from psmc_hil.replay.units import DriveConstants, UnitsError, decode_joints, drive_constants

#: Metadata record with the resolved configuration (key ``yaml``).
CONFIG_RECORD = "psmc_hil.config"
#: Default bit rate when the configuration does not say [bit/s].
DEFAULT_BITRATE = 1_000_000
_CONTACT_KINDS = ("wall", "force")
#: Slack on time comparisons [s]: the logged t = t0 + kT carries rounding of ~1e-15 s.
_EPS = 1e-9
_EVENT_LEVELS = {10: "debug", 20: "info", 30: "warn", 40: "error", 50: "fatal"}


@dataclass(frozen=True)
class AnalysisOptions:
    """Parameters of the summary.

    :param tolerance: recovery tolerance on ‖p − p_d‖ [m].
    :param rest_window: length of the rest-error window at the end [s].
    :param bus_window: window of the peak bus load [s].
    :param min_cut_cycles: shortest run of flagged cycles detected as a torque cut.
    """

    tolerance: float = 1e-3
    rest_window: float = 1.0
    bus_window: float = 1.0
    min_cut_cycles: int = 3


@dataclass(frozen=True)
class BusLoad:
    """Bus occupation from the logged frames (both directions).

    :param bitrate: bit rate used [bit/s].
    :param frames: number of frames.
    :param mean: busy fraction over the logged span [-].
    :param peak: largest busy fraction of the equal windows (≥ ``window``, < 2 ``window``)
        that tile the logged span; ≥ ``mean`` [-].
    :param window: shortest window length of ``peak`` [s].
    """

    bitrate: int
    frames: int
    mean: float
    peak: float
    window: float


@dataclass(frozen=True)
class JointTorque:
    """Largest torque of one joint against its limit (eq. 30).

    :param joint: joint index (Jacobian column).
    :param node_id: its drive's node id, None if the metadata has no drives.
    :param max_abs: max |τ_i| of the logged law output [N·m].
    :param max_abs_cmd: max |τ_i| decoded from the sent RPDO1 frames [N·m], NaN if unknown.
    :param limit: the joint's torque limit [N·m], NaN if unknown.
    :param name: the joint's name (``joints[].name`` of the logged configuration), "" if
        unknown.
    """

    joint: int
    node_id: int | None
    max_abs: float
    max_abs_cmd: float
    limit: float
    name: str = ""

    @property
    def ratio(self) -> float:
        """max |τ_i| / limit [-] (NaN when the limit is unknown)."""
        return self.max_abs / self.limit if self.limit > 0 else math.nan


@dataclass(frozen=True)
class KappaStats:
    """κ of eq. 31 over all cycles: min, mean and the fraction with κ < 1."""

    min: float
    mean: float
    saturated_fraction: float


@dataclass(frozen=True)
class Tracking:
    """‖p − p_d‖ in normal operation: RMS and max [m] over ``cycles`` cycles."""

    rms: float
    max: float
    cycles: int


@dataclass(frozen=True)
class Timing:
    """Loop timing from the per-cycle records [µs]."""

    lateness_p99_us: float
    lateness_max_us: float
    compute_p50_us: float
    compute_p99_us: float
    compute_max_us: float


@dataclass(frozen=True)
class AbnormalEvent:
    """One abnormal event and the recovery from it (definitions in the module doc).

    :param kind: ``torque_cut``, ``contact``, ``jump`` or the configured kind.
    :param start: start of the abnormal window [s].
    :param end: end of the abnormal window, where the recovery starts [s].
    :param source: ``config``, ``flags`` or ``config+flags``.
    :param error_at_end: ‖p − p_d‖ at the end [m].
    :param overshoot: overshoot along the recovery direction [m].
    :param overshoot_y: overshoot of y [m].
    :param recovery_time: time to within the tolerance [s], None if never.
    :param peak_speed: max ‖v‖ during the recovery [m/s].
    """

    kind: str
    start: float
    end: float
    source: str
    error_at_end: float
    overshoot: float
    overshoot_y: float
    recovery_time: float | None
    peak_speed: float


@dataclass(frozen=True)
class RestError:
    """Mean and max ‖p − p_d‖ over [start, end] at rest [m]."""

    start: float
    end: float
    mean: float
    max: float


@dataclass(frozen=True)
class Summary:
    """Everything ``psmc-hil replay`` reports about one log.

    :param duration: span of the cycles, first to last plus one period [s].
    :param cycles: number of cycle records.
    :param period: loop period [s].
    :param deadline_missed: cycles flagged DEADLINE_MISSED.
    :param flags: cycles per CycleFlag name (only those that occurred).
    :param log_events: ``/events`` messages per level name.
    :param first_error: the first event at level ERROR or above, ``"name: text"``.
    :param stop_reason: the first FATAL event (the gateway's safe stop), ``"name: text"``.
    """

    duration: float
    cycles: int
    period: float
    deadline_missed: int
    flags: dict[str, int]
    bus: BusLoad
    torques: list[JointTorque]
    kappa: KappaStats
    tracking: Tracking
    timing: Timing
    events: list[AbnormalEvent]
    rest: RestError | None
    tolerance: float
    log_events: dict[str, int] = field(default_factory=dict)
    first_error: str | None = None
    stop_reason: str | None = None


def summarize(log: Any, options: AnalysisOptions | None = None) -> Summary:
    """Compute the summary of one log.

    :param log: a ``psmc_hil.replay.reader.LogData`` (``states``, ``frames_rx``,
        ``frames_tx``, ``events``, ``metadata``).
    :param options: analysis parameters; defaults when None.
    :returns: the summary; fields that the log cannot give are NaN or None.
    """
    opts = options or AnalysisOptions()
    config = logged_config(log.metadata)
    states = log.states
    t = np.asarray(states["t"], dtype=np.float64)
    flags = np.asarray(states["flags"], dtype=np.int64)
    error = np.asarray(states["p_d"], dtype=np.float64) - np.asarray(states["p"], dtype=np.float64)
    error_norm = np.linalg.norm(error, axis=1) if error.size else np.zeros(t.size)
    period = _period(config, t)
    events = abnormal_events(config, t, flags, states, opts)
    windows = [
        _recovery(ev, i, events, t, error, error_norm, states, opts) for i, ev in enumerate(events)
    ]
    normal = _normal_mask(t, flags, windows, events)
    constants = _drives(log.metadata)
    return Summary(
        duration=float(t[-1] - t[0] + period) if t.size else 0.0,
        cycles=int(t.size),
        period=period,
        deadline_missed=int(np.count_nonzero(flags & CycleFlag.DEADLINE_MISSED)),
        flags={
            str(flag.name): int(np.count_nonzero(flags & flag))
            for flag in CycleFlag
            if np.any(flags & flag)
        },
        bus=bus_load(log.frames_rx, log.frames_tx, _bitrate(config), opts.bus_window),
        torques=_torques(states, log.frames_rx, log.frames_tx, constants, config),
        kappa=_kappa(np.asarray(states["kappa"], dtype=np.float64)),
        tracking=_tracking(error_norm[normal]),
        timing=_timing(states),
        events=[w.event for w in windows],
        rest=_rest(t, error_norm, config, opts.rest_window),
        tolerance=opts.tolerance,
        log_events=_count_levels(log.events),
        first_error=_first_event(log.events, 40),
        stop_reason=_first_event(log.events, 50),
    )


def logged_config(metadata: Mapping[str, Mapping[str, str]]) -> dict[str, Any]:
    """The resolved configuration of the ``psmc_hil.config`` record; {} if absent or unreadable."""
    text = metadata.get(CONFIG_RECORD, {}).get("yaml")
    if not text:
        return {}
    try:
        parsed = yaml.safe_load(text)
    except yaml.YAMLError:
        return {}
    return parsed if isinstance(parsed, dict) else {}


def section(config: Mapping[str, Any], name: str) -> Mapping[str, Any]:
    """``config[name]`` when it is a mapping, else {} (a damaged or foreign configuration
    must not stop the analysis)."""
    value = config.get(name)
    return value if isinstance(value, Mapping) else {}


def _list(value: object) -> list[Any]:
    return value if isinstance(value, list) else []


def frame_bits(
    dlc: npt.NDArray[np.integer[Any]], extended: npt.NDArray[np.bool_]
) -> npt.NDArray[np.int64]:
    """Worst-case bit time of each frame: 55 + 10n (11-bit id) or 80 + 10n (29-bit id)."""
    n = np.minimum(np.asarray(dlc, dtype=np.int64), MAX_DATA_LENGTH)
    head = np.where(
        np.asarray(extended, dtype=bool), EXTENDED_FRAME_BITS, STANDARD_FRAME_BITS
    )
    return head + DATA_BYTE_BITS * n


def bus_load(frames_rx: Any, frames_tx: Any, bitrate: int, window: float) -> BusLoad:
    """Bus load of the logged frames (error frames excluded, RTR frames carry no data).

    :param frames_rx: received frames (fields ``t_ns``, ``dlc``, ``is_rtr``,
        ``is_extended``, ``is_error``).
    :param frames_tx: sent frames, same fields.
    :param bitrate: bit rate [bit/s].
    :param window: peak window [s].
    """
    parts = []
    for frames in (frames_rx, frames_tx):
        t_ns = np.asarray(frames["t_ns"], dtype=np.int64)
        dlc = np.asarray(frames["dlc"], dtype=np.int64)
        bits = frame_bits(
            np.where(np.asarray(frames["is_rtr"], dtype=bool), 0, dlc), frames["is_extended"]
        )
        error = np.asarray(frames["is_error"], dtype=bool)
        if error.any():
            t_ns, bits = t_ns[~error], bits[~error]
        parts.append((t_ns, bits))
    count = sum(t.size for t, _ in parts)
    present = [(t, b) for t, b in parts if t.size]
    if count < 2:
        return BusLoad(bitrate, count, math.nan, math.nan, window)
    first = min(int(t.min()) for t, _ in present)
    last = max(int(t.max()) for t, _ in present)
    span = (last - first) / 1e9
    total_bits = sum(int(b.sum()) for _, b in present)
    mean = total_bits / bitrate / span if span > 0 else math.nan
    # Equal windows tiling the whole span: their mean is the mean, so the peak is not below
    # it (windows of exactly `window` s would leave a partial one out, or overlap).
    windows = int(span // window) if span > 0 else 0
    if windows < 2:
        return BusLoad(bitrate, count, mean, mean, window)
    per_window = np.zeros(windows)
    for t_ns, bits in present:
        index = ((t_ns - first) / (last - first) * windows).astype(np.int64)
        index = np.minimum(index, windows - 1)
        per_window += np.bincount(index, weights=bits, minlength=windows)
    peak = float(per_window.max() / bitrate / (span / windows))
    return BusLoad(bitrate, count, mean, peak, window)


@dataclass(frozen=True)
class _Window:
    event: AbnormalEvent
    until: float  # end of the excluded span (recovered, or the recovery window's end) [s]


def abnormal_events(
    config: Mapping[str, Any],
    t: npt.NDArray[np.float64],
    flags: npt.NDArray[np.int64],
    states: Any,
    options: AnalysisOptions,
) -> list[tuple[str, float, float, str]]:
    """The abnormal windows (kind, start, end, source), configured and detected, in time order."""
    first, last = (float(t[0]), float(t[-1])) if t.size else (math.inf, -math.inf)
    # Events the log does not reach did not happen in this run (a shortened run).
    configured = [ev for ev in _configured_events(config, first, last) if ev[1] <= last]
    detected = [("torque_cut", s, e, "flags") for s, e in _detected_cuts(t, flags, states, options)]
    merged: list[tuple[str, float, float, str]] = []
    used: set[int] = set()
    for kind, start, end, source in configured:
        for i, (_, d_start, d_end, _) in enumerate(detected):
            if kind == "torque_cut" and d_start <= end and d_end >= start:
                start, end, source = min(start, d_start), max(end, d_end), "config+flags"
                used.add(i)
        merged.append((kind, start, end, source))
    merged.extend(d for i, d in enumerate(detected) if i not in used)
    return sorted(merged, key=lambda ev: (ev[1], ev[2]))


def _configured_events(
    config: Mapping[str, Any], first: float, last: float
) -> list[tuple[str, float, float, str]]:
    """Abnormal windows of ``scenario.events``; a wall without ``start``/``end`` is there
    from the first / until the last cycle (a wall with neither is scenery, not an event)."""
    result = []
    for ev in _list(section(config, "scenario").get("events")):
        if not isinstance(ev, dict):
            continue
        kind = str(ev.get("kind", ""))
        start, end = ev.get("start"), ev.get("end")
        if kind == "jump" and _is_number(ev.get("t")):
            result.append(("jump", float(ev["t"]), float(ev["t"]), "config"))
        elif kind in _CONTACT_KINDS and (_is_number(start) or _is_number(end)):
            window = (
                float(start) if _is_number(start) else first,
                float(end) if _is_number(end) else last,
            )
            result.append(("contact", *window, "config"))
        elif _is_number(start) and _is_number(end):
            name = "torque_cut" if kind == "power_cut" else kind
            result.append((name, float(start), float(end), "config"))
    return result


def _is_number(value: object) -> TypeGuard[float]:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _detected_cuts(
    t: npt.NDArray[np.float64], flags: npt.NDArray[np.int64], states: Any, options: AnalysisOptions
) -> list[tuple[float, float]]:
    """Runs of cycles without torque at the drives, after they were first enabled [s, s]."""
    if t.size == 0:
        return []
    off = (flags & CycleFlag.DRIVES_NOT_ENABLED) != 0
    actual = np.asarray(states["torque_actual_raw"])
    command = np.asarray(states["torque_cmd_raw"])
    if actual.ndim == 2 and actual.shape[1] > 0 and command.shape == actual.shape:
        off |= np.all(actual == 0, axis=1) & np.any(command != 0, axis=1)
    enabled = np.flatnonzero(~off)
    if enabled.size == 0:
        return []
    edges = np.diff(np.concatenate(([0], off.astype(np.int8), [0])))
    starts = np.flatnonzero(edges == 1)
    stops = np.flatnonzero(edges == -1)  # first cycle after each run
    keep = (starts > enabled[0]) & (stops - starts >= options.min_cut_cycles)
    last = t.size - 1
    return [
        (float(t[first]), float(t[min(stop, last)]))
        for first, stop in zip(starts[keep].tolist(), stops[keep].tolist(), strict=True)
    ]


def _recovery(
    event: tuple[str, float, float, str],
    index: int,
    events: Sequence[tuple[str, float, float, str]],
    t: npt.NDArray[np.float64],
    error: npt.NDArray[np.float64],
    error_norm: npt.NDArray[np.float64],
    states: Any,
    options: AnalysisOptions,
) -> _Window:
    kind, start, end, source = event
    horizon = events[index + 1][1] if index + 1 < len(events) else math.inf
    span = np.flatnonzero((t >= end - _EPS) & (t < horizon - _EPS))
    nan = math.nan
    if span.size == 0:
        return _Window(AbnormalEvent(kind, start, end, source, nan, nan, nan, None, nan), end)
    e_end = error[span[0]]
    norm_end = float(error_norm[span[0]])
    direction = e_end / norm_end if norm_end > 0 else np.zeros_like(e_end)
    overshoot = max(0.0, -float(np.min(error[span] @ direction)))
    y_sign = math.copysign(1.0, e_end[1]) if e_end.size > 1 and e_end[1] != 0 else 0.0
    overshoot_y = max(0.0, -float(np.min(y_sign * error[span, 1]))) if y_sign else 0.0
    outside = np.flatnonzero(error_norm[span] > options.tolerance)
    if outside.size == 0:
        recovery: float | None = 0.0
        recovered = span[:1]
    elif outside[-1] + 1 < span.size:
        k = span[outside[-1] + 1]
        recovery = float(t[k] - end)
        recovered = span[: outside[-1] + 2]
    else:
        recovery = None
        recovered = span
    v = np.asarray(states["v"], dtype=np.float64)[recovered]
    peak_speed = float(np.max(np.linalg.norm(v, axis=1))) if v.size else nan
    until = end + recovery if recovery is not None else min(horizon, float(t[-1]))
    return _Window(
        AbnormalEvent(
            kind, start, end, source, norm_end, overshoot, overshoot_y, recovery, peak_speed
        ),
        until,
    )


def _normal_mask(
    t: npt.NDArray[np.float64],
    flags: npt.NDArray[np.int64],
    windows: Sequence[_Window],
    events: Sequence[tuple[str, float, float, str]],
) -> npt.NDArray[np.bool_]:
    normal = (flags & (CycleFlag.DRIVES_NOT_ENABLED | CycleFlag.SAFE_STOP)) == 0
    for (_, start, _, _), window in zip(events, windows, strict=True):
        normal &= ~((t >= start - _EPS) & (t <= window.until + _EPS))
    return normal


def _tracking(error_norm: npt.NDArray[np.float64]) -> Tracking:
    if error_norm.size == 0:
        return Tracking(math.nan, math.nan, 0)
    return Tracking(
        rms=float(np.sqrt(np.mean(error_norm**2))),
        max=float(np.max(error_norm)),
        cycles=int(error_norm.size),
    )


def _kappa(kappa: npt.NDArray[np.float64]) -> KappaStats:
    finite = kappa[np.isfinite(kappa)]
    if finite.size == 0:
        return KappaStats(math.nan, math.nan, math.nan)
    return KappaStats(
        min=float(finite.min()),
        mean=float(finite.mean()),
        saturated_fraction=float(np.count_nonzero(finite < 1.0) / finite.size),
    )


def _timing(states: Any) -> Timing:
    lateness = np.asarray(states["lateness_ns"], dtype=np.float64) / 1e3
    compute = np.asarray(states["compute_ns"], dtype=np.float64) / 1e3
    if lateness.size == 0:
        return Timing(math.nan, math.nan, math.nan, math.nan, math.nan)
    return Timing(
        lateness_p99_us=float(np.percentile(lateness, 99)),
        lateness_max_us=float(lateness.max()),
        compute_p50_us=float(np.percentile(compute, 50)),
        compute_p99_us=float(np.percentile(compute, 99)),
        compute_max_us=float(compute.max()),
    )


def _rest(
    t: npt.NDArray[np.float64],
    error_norm: npt.NDArray[np.float64],
    config: Mapping[str, Any],
    window: float,
) -> RestError | None:
    if t.size == 0:
        return None
    start = max(float(t[-1]) - window, trajectory_end(config))
    mask = t >= start - _EPS
    if start >= float(t[-1]) or not np.any(mask):
        return None
    return RestError(
        start=start,
        end=float(t[-1]),
        mean=float(error_norm[mask].mean()),
        max=float(error_norm[mask].max()),
    )


def trajectory_end(config: Mapping[str, Any]) -> float:
    """Experiment time after which the configured desired position stands still [s].

    figure-eight: 9Λ/8 (Section IV); step: t_step; hold: −inf. Unknown → −inf.
    """
    trajectory = section(config, "trajectory")
    kind = trajectory.get("kind")
    if kind == "figure_eight":
        nested = section(trajectory, "figure_eight")
        lam = nested.get("Lambda", trajectory.get("Lambda", 6.0))
        return 9.0 * float(lam) / 8.0 if _is_number(lam) else -math.inf
    if kind == "step":
        nested = section(trajectory, "step")
        t_step = nested.get("t_step", trajectory.get("t_step"))
        return float(t_step) if _is_number(t_step) else -math.inf
    return -math.inf


def _period(config: Mapping[str, Any], t: npt.NDArray[np.float64]) -> float:
    period = section(config, "loop").get("period")
    if _is_number(period) and period > 0:
        return float(period)
    if t.size >= 2:
        return float(np.median(np.diff(t)))
    return math.nan


def _bitrate(config: Mapping[str, Any]) -> int:
    bitrate = section(config, "bus").get("bitrate")
    return int(bitrate) if _is_number(bitrate) and bitrate > 0 else DEFAULT_BITRATE


def _node_ids(config: Mapping[str, Any]) -> list[int] | None:
    joints = _list(config.get("joints"))
    if not joints:
        return None
    ids = [j.get("node_id") for j in joints if isinstance(j, dict)]
    numbers = [i for i in ids if isinstance(i, int)]
    return numbers if len(numbers) == len(joints) else None


def _drives(metadata: Mapping[str, Mapping[str, str]]) -> list[DriveConstants] | None:
    try:
        return drive_constants(metadata)
    except UnitsError:
        return None


def _torques(
    states: Any,
    frames_rx: Any,
    frames_tx: Any,
    constants: list[DriveConstants] | None,
    config: Mapping[str, Any],
) -> list[JointTorque]:
    """Per joint: max |τ| logged and sent, against the limit of the drives metadata (or,
    without it, of the logged configuration's ``joints[].torque_limit``)."""
    tau = np.asarray(states["tau"], dtype=np.float64)
    m = tau.shape[1] if tau.ndim == 2 else 0
    by_node = {c.node_id: c for c in constants or []}
    known: list[int] = _node_ids(config) or sorted(by_node)
    node_ids: list[int | None] = [*known[:m]]
    node_ids += [None] * (m - len(node_ids))
    joints = [j for j in _list(config.get("joints")) if isinstance(j, dict)]
    configured = [j.get("torque_limit") for j in joints]
    names = [str(j.get("name", "")) for j in joints]
    present = [by_node[n] for n in node_ids if n in by_node]
    decoded = {s.node_id: s for s in decode_joints(frames_rx, frames_tx, present)}
    result = []
    for i, node in enumerate(node_ids):
        max_abs = float(np.max(np.abs(tau[:, i]))) if tau.shape[0] else math.nan
        c = by_node.get(node) if node is not None else None
        limit = c.torque_limit if c is not None else math.nan
        fallback = configured[i] if i < len(configured) else None
        if not math.isfinite(limit) and _is_number(fallback):
            limit = float(fallback)
        cmd = decoded[c.node_id].tau_cmd if c is not None else np.zeros(0)
        max_cmd = float(np.max(np.abs(cmd))) if cmd.size else math.nan
        name = names[i] if i < len(names) else ""
        result.append(JointTorque(i, node, max_abs, max_cmd, limit, name))
    return result


def _count_levels(events: Sequence[tuple[int, int, str, str]]) -> dict[str, int]:
    counts: dict[str, int] = {}
    for _, level, _, _ in events:
        name = _EVENT_LEVELS.get(int(level), str(level))
        counts[name] = counts.get(name, 0) + 1
    return counts


def _first_event(events: Sequence[tuple[int, int, str, str]], level: int) -> str | None:
    """``"name: text"`` of the first event at ``level`` or above."""
    for _, event_level, name, msg in events:
        if int(event_level) >= level:
            return f"{name}: {msg}"
    return None
