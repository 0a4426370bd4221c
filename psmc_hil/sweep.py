"""``psmc-hil sweep``: a grid of configuration overrides × seeds on the lockstep rig.

::

    psmc-hil sweep --config FILE --grid KEY=V1,V2,... [--grid ...] [--seeds N] [--duration S]
                   --out DIR [--workers N] [--scheduler tcp://HOST:PORT] [--no-frames]

Writes ``DIR/results.parquet`` (one row per run: :mod:`psmc_hil.sweep_worker`),
``DIR/runs/<run>.mcap`` and ``DIR/metrics.png`` (:mod:`psmc_hil.sweep_results`). Every input
is checked before the first run (each point's configuration validated, the scheduler
reached): a problem is one line and exit 2. A run that safe-stops is a result. Exit codes:
0 every point ran; 1 some point has no result (its row says why: ``safe_stop = lost``);
2 usage or configuration error.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

from psmc_hil.errors import ConfigError
from psmc_hil.exit_codes import EXIT_OK, EXIT_USAGE

#: Points of the sweep are missing (the other codes: :mod:`psmc_hil.exit_codes`).
EXIT_INCOMPLETE = 1


def add_sweep_command(commands: Any) -> None:
    """Register ``sweep`` on the CLI's subparsers; ``args.handler`` runs it."""
    sweep = commands.add_parser(
        "sweep",
        help="run a grid of overrides x seeds on the lockstep rig (local pool or Dask)",
        description="Run every point of a grid (x seeds) on the lockstep virtual rig.",
    )
    sweep.add_argument("--config", required=True, metavar="FILE", help="configuration (YAML)")
    sweep.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="KEY=V1,V2,...",
        help="swept key by dotted path and its values (YAML; repeatable: the cartesian product)",
    )
    sweep.add_argument("--seeds", type=int, default=1, metavar="N",
                       help="seeds per point: scenario.seed and the next N-1 (default 1)")
    sweep.add_argument("--duration", type=float, metavar="S", help="override scenario.duration")
    sweep.add_argument("--out", required=True, type=Path, metavar="DIR", help="output folder")
    sweep.add_argument("--workers", type=int, metavar="N",
                       help=f"local worker processes (default: the cores, {os.cpu_count()})")
    sweep.add_argument("--scheduler", metavar="ADDRESS",
                       help="run on this existing Dask cluster (tcp://HOST:PORT)")
    sweep.add_argument("--no-frames", action="store_true",
                       help="log the cycle states and events only, not the CAN frames")
    sweep.set_defaults(handler=run_sweep)


def run_sweep(args: argparse.Namespace) -> int:
    """Carry out ``psmc-hil sweep``; returns the exit code."""
    try:
        return _sweep(args)
    except ConfigError as exc:
        print(" ".join(f"psmc-hil sweep: error: {exc}".split()), file=sys.stderr)
        return EXIT_USAGE


def _sweep(args: argparse.Namespace) -> int:
    from psmc_hil.replay.state_table import require
    from psmc_hil.sweep_engine import run_dask, run_local
    from psmc_hil.sweep_plan import build_points, parse_grid
    from psmc_hil.sweep_results import results_frame, write_plot, write_results

    for module in ("pandas", "pyarrow", "matplotlib", "tqdm"):
        try:
            require(module, "sweep")
        except ImportError as exc:
            raise ConfigError(str(exc)) from None
    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    if workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}")
    if args.scheduler is not None and args.workers is not None:
        raise ConfigError("--workers is for the local pool; a --scheduler cluster has its own")
    out: Path = args.out
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ConfigError(f"--out {out}: exists and is not an empty folder (nothing overwritten)")
    axes = [parse_grid(text) for text in args.grid]
    points = build_points(
        Path(args.config), axes, seeds=args.seeds, duration=args.duration,
        log_frames=not args.no_frames,
    )
    keys = [axis.key for axis in axes]
    with _engine(args.scheduler) as client:
        runs = out / "runs"
        runs.mkdir(parents=True, exist_ok=True)
        runs_dir = str(runs.resolve())
        bar = _progress_bar(len(points))
        try:
            if client is None:
                rows = run_local(points, runs_dir, workers, lambda _row: bar.update(1))
            else:
                rows = run_dask(points, runs_dir, client, lambda _row: bar.update(1))
        finally:
            bar.close()
    frame = results_frame(rows)
    write_results(frame, out / "results.parquet")
    write_plot(frame, keys, out / "metrics.png", f"psmc-hil sweep of {args.config}")
    lost = int((frame["safe_stop"] == "lost").sum())
    stopped = int((frame["exit_code"] == 3).sum())
    unsafe = int((~frame["torque_within_limit"] & (frame["safe_stop"] != "lost")).sum())
    print(f"psmc-hil sweep: {len(frame)} runs: {len(frame) - stopped - lost} done, "
          f"{stopped} safe stops, {lost} without a result; torque beyond its limit in {unsafe}")
    print(f"wrote {out / 'results.parquet'}, {out / 'metrics.png'}, {len(rows)} logs in {runs}")
    return EXIT_INCOMPLETE if lost else EXIT_OK


def _engine(scheduler: str | None) -> Any:
    import contextlib

    from psmc_hil.sweep_engine import dask_client

    return contextlib.nullcontext(None) if scheduler is None else dask_client(scheduler)


def _progress_bar(total: int) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, unit="run", desc="sweep", disable=not sys.stderr.isatty())
