"""What the command line asks of one gateway run, beside the configuration."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class RunOptions:
    """Options of one ``psmc-hil run`` / ``psmc-hil --virtual`` invocation.

    The CLI has already applied ``duration``, ``seed`` and ``out`` to the configuration
    (:meth:`psmc_hil.config_model.Config.with_overrides`); they are repeated here so the gateway
    can tell what the user overrode.

    :param virtual: run on the virtual rig (simulated drives and plant) instead of hardware.
    :param realtime: on the virtual rig, run on the wall clock with the drives in their own
        process behind the broker; ``False``: lockstep simulated time in-process.
    :param duration: experiment duration override, s; ``None``: the configuration's.
    :param out: MCAP output file override; ``None``: the configuration's ``log.path``.
    :param seed: random seed override; ``None``: the configuration's ``scenario.seed``.
    :param progress: show progress (stdout is a terminal).
    :param force: write the log over an existing file (:mod:`psmc_hil.log_target`).
    :param log_frames: log every CAN frame (``/can/rx``, ``/can/tx``); ``False``: the cycle
        states and events only (``psmc-hil sweep --no-frames``; the log's bus load is then 0).
    :param live: serve the run to Foxglove at ``[HOST:]PORT`` (:mod:`psmc_hil.live`);
        ``None``: no live view.
    :param pace: lockstep: simulated seconds per wall-clock second (default 1.0 with
        ``live``); ``None``: as fast as it runs.
    """

    virtual: bool = False
    realtime: bool = False
    duration: float | None = None
    out: Path | None = None
    seed: int | None = None
    progress: bool = False
    force: bool = False
    log_frames: bool = True
    live: str | None = None
    pace: float | None = None
