"""Benchmark: ``psmc-hil --virtual`` end to end, lockstep, everything logged.

Runs the default virtual rig (configs/virtual.yaml: 9 simulated seconds, two drives, the plant,
the paper's experiment) in this process several times and reports the median wall time of the
whole run (bring-up, loop, shutdown, log closed) and of the loop alone, with the real-time
factor (target ≥ 10×). The baseline, measured in the same run, is the bare virtual rig driven by
the minimal master of tools/bench_rig.py (the same frames, no control law, no logging): the
ratio says what the gateway costs on top of the simulation it drives. It also times DESIGN.md's
yardstick of a machine's speed, two ``simple_pid.PID`` calls (about 2.4 µs where its targets were
set), and prints the whole run's factor scaled to that speed.

Usage: ``python tools/bench_gateway.py [--repeat 3] [--duration 9]``
"""

from __future__ import annotations

import argparse
import contextlib
import io
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tools"))

import bench_control  # noqa: E402
import bench_rig  # noqa: E402

import psmc_hil.loop as loop_module  # noqa: E402
from psmc_hil.config import load_config  # noqa: E402
from psmc_hil.gateway import run_gateway  # noqa: E402
from psmc_hil.options import RunOptions  # noqa: E402

#: Two simple_pid.PID calls on the machine DESIGN.md's targets were set on, µs.
REFERENCE_PID_PAIR_US = 2.4


def pid_pair_us(cycles: int = 200, batches: int = 101) -> float:
    """Median time of two ``simple_pid.PID`` calls on this machine now, µs: tools/bench_control.py's
    baseline, measured its way."""
    run = bench_control.pid_batch(bench_control.make_inputs(cycles, error=1e-4))
    run()  # warm up
    return statistics.median(bench_control.us_per_step(run, cycles) for _ in range(batches))


def one_run(duration: float, out: Path) -> tuple[float, float]:
    """Wall time of one whole run and of its loop, s."""
    loop_wall: list[float] = []
    real_run = loop_module.ControlLoop.run

    def timed(self: loop_module.ControlLoop) -> loop_module.LoopResult:
        t = time.perf_counter()
        result = real_run(self)
        loop_wall.append(time.perf_counter() - t)
        return result

    loop_module.ControlLoop.run = timed  # type: ignore[method-assign]
    try:
        config = load_config(ROOT / "configs" / "virtual.yaml", virtual=True)
        config = config.with_overrides(duration=duration)
        start = time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()):
            code = run_gateway(config, RunOptions(virtual=True, out=out))
        total = time.perf_counter() - start
    finally:
        loop_module.ControlLoop.run = real_run  # type: ignore[method-assign]
    if code != 0:
        raise SystemExit(f"the run ended with exit code {code}")
    return total, loop_wall[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--duration", type=float, default=9.0, help="simulated s")
    args = parser.parse_args()
    totals, loops, bare = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeat):
            wall, _ = bench_rig.run(args.duration, with_rig=True)
            bare.append(wall)
            total, loop = one_run(args.duration, Path(tmp) / f"run{i}.mcap")
            totals.append(total)
            loops.append(loop)
    total, loop, rig = (statistics.median(x) for x in (totals, loops, bare))
    print(f"psmc-hil --virtual, {args.duration:g} s simulated, median of {args.repeat}")
    print(f"  whole run: wall {total:.3f} s, real-time factor {args.duration / total:.1f}x")
    print(f"  loop only: wall {loop:.3f} s, real-time factor {args.duration / loop:.1f}x "
          "(target >= 10x)")
    print(f"  baseline, bare rig + minimal master: wall {rig:.3f} s, "
          f"real-time factor {args.duration / rig:.1f}x")
    print(f"  ratio loop / bare rig: {loop / rig:.2f}")
    pair = pid_pair_us()
    print(f"  machine speed: two simple_pid.PID calls take {pair:.2f} us here "
          f"(DESIGN.md's targets: {REFERENCE_PID_PAIR_US} us); the whole run at that speed: "
          f"{args.duration / total * pair / REFERENCE_PID_PAIR_US:.1f}x")


if __name__ == "__main__":
    main()
