"""The Python API: run one experiment, open a log as pandas tables (README "Python API").

::

    import psmc_hil
    result = psmc_hil.run("configs/virtual.yaml", overrides={"controller.H": 0.05},
                          duration=3.0, out="h005.mcap")
    result.exit_code, result.trip, result.summary["tracking"]["rms"]
    log = psmc_hil.open_log(result.log_path)
    log.states[["t", "p_x", "p_y", "tau_left"]]

Quiet: nothing is printed; what a run reports goes to the ``psmc_hil.*`` loggers (the summary
to ``psmc_hil.report`` at INFO). Usable from any thread and from Jupyter: no signal handler is
installed, and concurrent lockstep runs give the same message data as each alone.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import can

from psmc_hil.config import load_config
from psmc_hil.config_model import Config
from psmc_hil.errors import ConfigError, HilError
from psmc_hil.exit_codes import EXIT_SAFE_STOP
from psmc_hil.options import RunOptions
from psmc_hil.overrides import normalise

if TYPE_CHECKING:
    import pandas as pd

    from psmc_hil.replay.logdata import LogData



@dataclass(frozen=True)
class RunResult:
    """The outcome of :func:`run`.

    :param exit_code: 0 done, 1 done but the log lost messages, 3 safe stop (as ``psmc-hil run``).
    :param log_path: the MCAP file written.
    :param summary: the dict ``psmc-hil replay --json`` prints for it; ``{}`` when the log
        cannot be read.
    :param trip: what ended the run in a safe stop: the watchdog's name (``feedback_missing``),
        ``bring_up``, or an error's class name when one escaped the gateway; ``""``: none.
    :param error: the one line of an error that escaped the gateway (exit 3), else ``""``.
    """

    exit_code: int
    log_path: Path
    summary: dict[str, Any] = field(repr=False)
    trip: str = ""
    error: str = ""


def run(
    config: Config | str | os.PathLike[str],
    *,
    virtual: bool = True,
    realtime: bool = False,
    overrides: Mapping[str, Any] | Iterable[tuple[str, Any]] | None = None,
    duration: float | None = None,
    seed: int | None = None,
    out: str | os.PathLike[str] | None = None,
    log_frames: bool = True,
    force: bool = False,
    live: str | None = None,
    pace: float | None = None,
) -> RunResult:
    """Run one experiment, as ``psmc-hil run`` does, and summarise its log.

    :param config: a configuration file, or a loaded :class:`~psmc_hil.config_model.Config`.
    :param virtual: on the virtual rig (default) instead of the configured CAN bus.
    :param realtime: on the virtual rig, wall clock with the drives in their own process;
        default lockstep (deterministic).
    :param overrides: ``{"controller.K": 5e4, "joints.0.torque_limit": 20}``: dotted keys as
        ``--set`` takes them (values as parsed, not YAML text).
    :param duration: ``scenario.duration`` override, s.
    :param seed: ``scenario.seed`` override.
    :param out: the MCAP file; default the configuration's ``log.path``.
    :param log_frames: log every CAN frame; ``False``: cycle states and events only.
    :param force: write the log over an existing file (``--force``; never over an input).
    :param live: serve the run to Foxglove at ``"[HOST:]PORT"`` (``--live``; the ``live``
        extra); the address is reported on ``psmc_hil.report``.
    :param pace: lockstep: simulated seconds per wall-clock second (``--pace``; 1.0 with
        ``live``).
    :raises ConfigError: the configuration or an override is invalid (the CLI's exit 2).
    :raises HilError: the bus, the rig or the log cannot be opened (the CLI's exit 2).
    """
    from drivers.errors import DriveConfigError, DriveError
    from psmc_hil.gateway import run_gateway
    from psmc_hil.stop import StopRequest

    loaded = _load(config, virtual)
    out_path = Path(out) if out is not None else None
    loaded = loaded.with_overrides(
        duration=duration, seed=seed, log_path=out_path, settings=normalise(overrides)
    )
    if out_path is None:
        from datetime import UTC, datetime

        out_path = loaded.output_path(datetime.now(UTC))
    options = RunOptions(
        virtual=loaded.is_virtual,
        realtime=realtime,
        duration=duration,
        out=out_path,
        seed=seed,
        log_frames=log_frames,
        force=force,
        live=live,
        pace=pace,
    )
    try:
        code = run_gateway(loaded, options, StopRequest())
    except (ConfigError, DriveConfigError, OSError):
        raise
    except (HilError, DriveError, can.CanError) as exc:
        line = " ".join(f"{type(exc).__name__}: {exc}".split())
        return RunResult(EXIT_SAFE_STOP, out_path, _summary_or_empty(out_path),
                         type(exc).__name__, line)
    summary = _summary_or_empty(out_path)
    return RunResult(code, out_path, summary, trip_of(summary) if code else "")


def _load(config: Config | str | os.PathLike[str], virtual: bool) -> Config:
    if isinstance(config, Config):
        if virtual and not config.is_virtual:
            raise ConfigError(
                f"{config.source_path}: virtual=True needs the configuration loaded for the "
                "virtual rig: psmc_hil.config.load_config(path, virtual=True), or pass the path"
            )
        return config
    return load_config(Path(config), virtual=virtual)


def trip_of(summary: Mapping[str, Any]) -> str:
    """The safe stop's cause from a summary's ``stop_reason`` (its first FATAL event):
    ``watchdog.X: ...`` → ``X``; the gateway's failed bring-up → ``bring_up``; none → ``""``."""
    reason = summary.get("stop_reason")
    if not isinstance(reason, str) or not reason:
        return ""
    source, _, text = reason.partition(": ")
    if source.startswith("watchdog."):
        return source.removeprefix("watchdog.")
    if text.startswith("bring-up failed"):
        return "bring_up"
    return source


def _summary_or_empty(path: Path) -> dict[str, Any]:
    from psmc_hil.replay.reader import LogReadError, read_log

    try:
        return summary_dict(read_log(path))
    except LogReadError:
        return {}


def summary_dict(log: LogData) -> dict[str, Any]:
    """The dict ``psmc-hil replay --json FILE`` prints (JSON types: lists, None for NaN)."""
    from psmc_hil.replay.analysis import summarize
    from psmc_hil.replay.table import LabelledSummary, summary_to_dict

    item = LabelledSummary.of(Path(log.path).name, log, summarize(log))
    parsed: dict[str, Any] = json.loads(json.dumps(summary_to_dict(item)))
    return parsed


@dataclass(frozen=True)
class Log:
    """A gateway log as pandas tables (:func:`open_log`).

    :param path: the file.
    :param states: one row per cycle; columns in ``psmc_hil.replay.state_table`` (``t``,
        ``p_x``, ``p_y``, ``p_d_x``, ``q_<joint>``, ``tau_<joint>``, ``kappa``, ``flags``, ...).
    :param frames: every CAN frame of both directions in time order: ``t`` (log time, s),
        ``direction`` (``"rx"``/``"tx"``), ``id``, ``dlc``, ``data`` (bytes), ``is_extended``,
        ``is_rtr``, ``is_error``.
    :param events: ``t`` (log time, s), ``level`` (``DEBUG`` ... ``FATAL``), ``name``, ``msg``.
    :param summary: the dict of ``psmc-hil replay --json``.
    :param metadata: the MCAP metadata records (``psmc_hil.run``, ``psmc_hil.config``, ...).
    :param read_report: the reader's one line (``read 9.0 s of 9.0 s (100 %)``).
    """

    path: Path
    states: pd.DataFrame = field(repr=False)
    frames: pd.DataFrame = field(repr=False)
    events: pd.DataFrame = field(repr=False)
    summary: dict[str, Any] = field(repr=False)
    metadata: dict[str, dict[str, str]] = field(repr=False)
    read_report: str = ""


def open_log(path: str | os.PathLike[str]) -> Log:
    """Read a gateway MCAP log into pandas tables (needs the ``api`` extra: pandas).

    :raises LogReadError: the file cannot be read at all (a truncated or damaged log is read as
        far as it goes; ``read_report`` says what is missing).
    """
    from psmc_hil.replay.reader import read_log
    from psmc_hil.replay.state_table import state_frame

    log = read_log(path)
    return Log(
        path=Path(path),
        states=state_frame(log),
        frames=_frames(log),
        events=_events(log),
        summary=summary_dict(log),
        metadata=log.metadata,
        read_report=log.report.describe(),
    )


def _frames(log: LogData) -> pd.DataFrame:
    import numpy as np

    from psmc_hil.replay.state_table import require

    pd = require("pandas")

    rx, tx = log.frames_rx, log.frames_tx
    both = np.concatenate([rx, tx])
    direction = np.array(["rx"] * len(rx) + ["tx"] * len(tx), dtype=object)
    order = np.argsort(both["t_ns"], kind="stable")  # rx first on ties
    both, direction = both[order], direction[order]
    data = [bytes(row[:dlc]) for row, dlc in zip(both["data"], both["dlc"], strict=True)]
    return pd.DataFrame(
        {
            "t": both["t_ns"] / 1e9,
            "direction": direction,
            "id": both["id"].astype(np.int64),
            "dlc": both["dlc"].astype(np.int64),
            "data": data,
            "is_extended": both["is_extended"],
            "is_rtr": both["is_rtr"],
            "is_error": both["is_error"],
        }
    )


def _events(log: LogData) -> pd.DataFrame:
    from psmc_hil.log.schemas import LogLevel
    from psmc_hil.replay.state_table import require

    pd = require("pandas")

    def level_name(level: int) -> str:
        try:
            return LogLevel(level).name
        except ValueError:
            return str(level)

    return pd.DataFrame(
        {
            "t": [e.t_ns / 1e9 for e in log.events],
            "level": [level_name(e.level) for e in log.events],
            "name": [e.name for e in log.events],
            "msg": [e.msg for e in log.events],
        }
    )
