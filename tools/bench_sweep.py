"""Benchmark: ``psmc-hil sweep`` of 16 points of the paper's 9 s experiment, side by side on
the local process pool with 1 and 2 workers and on a 2-worker Dask ``LocalCluster`` (127.0.0.1).

Prints the wall time of each, and:

- scaling: wall(pool, 1 worker) / wall(pool, 2 workers), target ≥ 1.7× (on 2 free cores);
- Dask overhead per run: (wall(Dask, 2 workers) − wall(pool, 2 workers)) / 16, as a share of
  the pool's wall time per run, target ≤ 5 % (the cluster is started before the clock runs:
  ``--scheduler`` takes an existing cluster; its start-up is printed apart);
- runs per minute per core on the 2-worker pool, with and without ``--no-frames``.

The machine's load average before and after is printed: the figures are only as good as the
cores were free; the rounds are interleaved (the order rotated each round) and the medians
reported. Usage:
``python tools/bench_sweep.py [--points 16] [--duration 9] [--repeat 3]``
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from psmc_hil.sweep_engine import dask_client, local_cluster, run_dask, run_local
from psmc_hil.sweep_plan import Axis, Point, build_points

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "virtual.yaml"


def grid(points: int) -> list[Axis]:
    """``points`` values of controller.H around Table I's (0.05 ... 0.2 s)."""
    return [Axis("controller.H", tuple(round(0.05 + 0.15 * k / max(points - 1, 1), 4)
                                       for k in range(points)))]


def timed(run: Callable[[str], list[dict[str, Any]]]) -> tuple[float, list[dict[str, Any]]]:
    with tempfile.TemporaryDirectory(prefix="bench_sweep_") as tmp:
        t = time.perf_counter()
        rows = run(tmp)
        return time.perf_counter() - t, rows


def check(rows: list[dict[str, Any]], what: str) -> None:
    bad = [r["run"] for r in rows if r["exit_code"] != 0]
    if bad:
        raise SystemExit(f"{what}: runs {bad} did not complete: {rows[0].get('error')}")


def pool_startup(workers: int) -> float:
    """Wall time to start a local pool and import the worker's modules in each process, s."""
    import concurrent.futures
    import multiprocessing

    t = time.perf_counter()
    context = multiprocessing.get_context("forkserver")
    with concurrent.futures.ProcessPoolExecutor(workers, mp_context=context) as pool:
        list(pool.map(_import_worker, range(workers)))
    return time.perf_counter() - t


def _import_worker(_k: int) -> None:
    import psmc_hil.sweep_worker  # noqa: F401 - what a first point imports


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=16)
    parser.add_argument("--duration", type=float, default=9.0)
    parser.add_argument("--repeat", type=int, default=3, help="rounds, interleaved (median)")
    args = parser.parse_args()
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())} "
          f"({os.cpu_count()} cores)")
    plans: dict[bool, list[Point]] = {
        frames: build_points(CONFIG, grid(args.points), duration=args.duration,
                             log_frames=frames)
        for frames in (True, False)
    }
    pts = plans[True]
    walls: dict[str, list[float]] = {}

    def record(name: str, run: Callable[[str], list[dict[str, Any]]]) -> None:
        wall, rows = timed(run)
        check(rows, name)
        walls.setdefault(name, []).append(wall)

    t = time.perf_counter()
    with local_cluster(2) as cluster, dask_client(cluster.scheduler_address) as client:
        startup = time.perf_counter() - t
        cases: list[tuple[str, Callable[[str], list[dict[str, Any]]]]] = [
            ("pool-1", lambda d: run_local(pts, d, 1, _noop)),
            ("pool-2", lambda d: run_local(pts, d, 2, _noop)),
            ("dask-2", lambda d: run_dask(pts, d, client, _noop)),
            ("pool-2-no-frames", lambda d: run_local(plans[False], d, 2, _noop)),
        ]
        for k in range(args.repeat):  # interleaved, the order rotated every round: a change
            for name, run in cases[k % 4:] + cases[: k % 4]:  # of load hits each case alike
                record(name, run)
    start_pool = statistics.median(pool_startup(2) for _ in range(3))
    wall = {name: statistics.median(walls[name]) for name, _ in cases}
    n = len(pts)
    print(f"{n} points x {args.duration:g} s experiment (configs/virtual.yaml, grid over "
          f"controller.H), median of {args.repeat} interleaved rounds")
    print(f"{'':24}{'wall s':>9}{'s/run':>9}   all rounds, s")
    for name, value in wall.items():
        rounds = " ".join(f"{v:.1f}" for v in walls[name])
        print(f"{name:24}{value:9.1f}{value / n:9.2f}   {rounds}")
    print(f"{'(pool start-up, 2)':24}{start_pool:9.1f}   (in each pool-N wall)")
    print(f"{'(dask cluster start-up)':24}{startup:9.1f}   (not in dask-2: an existing cluster)")
    scaling = wall["pool-1"] / wall["pool-2"]
    overhead = (wall["dask-2"] - wall["pool-2"]) / n
    share = overhead / (wall["pool-2"] / n)
    per_core = n / (wall["pool-2"] / 60) / 2
    per_core_lean = n / (wall["pool-2-no-frames"] / 60) / 2
    print(f"scaling 2/1 workers (pool): {scaling:.2f}x (target >= 1.7x)")
    print(f"Dask overhead per run: {overhead * 1e3:+.0f} ms = {share * 100:+.1f} % of the "
          f"pool's {wall['pool-2'] / n:.2f} s per run (target <= 5 %)")
    print(f"runs per minute per core (2 workers): {per_core:.1f} with frames, "
          f"{per_core_lean:.1f} with --no-frames ({per_core_lean / per_core:.2f}x)")
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


def _noop(_row: dict[str, Any]) -> None:
    return None


if __name__ == "__main__":
    main()
