"""Benchmark: the real-time loop at 1 kHz beside a bare loop, in the same session.

Each of ``--runs`` rounds: first a bare loop (the gateway's own RealTimeClock sleeping to
absolute deadlines, no work; on the gateway's CPUs and at its SCHED_FIFO priority, as the
configuration asks) runs for ``--seconds``; then ``psmc-hil run --virtual --realtime`` (the
simulated drives and the plant hosted in the broker's process, the gateway on the wall clock,
everything logged) runs for the same time; ``--drives-process`` runs the older layout instead
(the drives in a second process, a client of the broker). It also prints how many cycles missed
the feedback deadline and the exit code (3: a watchdog ended the run early; the figures then
cover the cycles run), and when the virtual rig fell behind real time (its broker was not run for a
millisecond or more: ``psmc_hil.rig_behind``), with the safe stops that came of it.
Both report wake-up lateness p50/p99/p99.9/max and missed cycles
(a cycle whose commands went out after the next SYNC; for the bare loop, a wake-up a whole
period late). Target: the gateway's p99 within 1.5× of the bare loop's, and no missed cycle
except where the bare loop misses too. The gateway's figures are read back from its MCAP log.

After the rounds, a summary: whole runs (exit 0), the medians over the rounds of the feedback
p99 and of the lateness ratio. Issue 13's targets with ``configs/virtual-realtime.yaml``, 10 runs
of 60 s: whole runs >= 8 of 10, feedback after SYNC p99 <= 450 us, lateness p99 <= 1.5x the bare
loop's.

Usage: ``python tools/bench_realtime.py [--runs 1] [--seconds 60] [--config
configs/virtual.yaml] [--drives-process] [--keep-logs DIR]``
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import io
import os
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from psmc_hil.clock import RealTimeClock
from psmc_hil.config import Config, load_config
from psmc_hil.gateway import run_gateway
from psmc_hil.log.schemas import CycleFlag, LogLevel
from psmc_hil.options import RunOptions
from psmc_hil.replay.reader import read_log
from psmc_hil.rig_behind import SUMMARY_SOURCE, TRIP_SOURCE
from psmc_hil.rtos import set_fifo_priority
from psmc_hil.virtual_rig import split_cpus

ROOT = Path(__file__).resolve().parent.parent
PERIOD_NS = 1_000_000


def bare_loop_like_the_gateway(seconds: float, config: Config) -> tuple[np.ndarray, int]:
    """:func:`bare_loop` in a thread of its own with the gateway loop's CPUs (those the rig's
    broker leaves) and SCHED_FIFO priority."""
    result: list[tuple[np.ndarray, int]] = []

    def run() -> None:
        split = split_cpus(os.sched_getaffinity(0), config.loop.cpu)
        if config.loop.cpu is not None:
            os.sched_setaffinity(0, {config.loop.cpu})
        elif split is not None:
            os.sched_setaffinity(0, split[1])
        if config.loop.priority is not None:
            set_fifo_priority(config.loop.priority)
        result.append(bare_loop(seconds, round(config.loop.sleep_margin * 1e9), config.loop.spin))

    thread = threading.Thread(target=run, name="bare-loop")
    thread.start()
    thread.join()
    return result[0]


def bare_loop(seconds: float, margin_ns: int, spin: bool) -> tuple[np.ndarray, int]:
    """Lateness of every wake-up of a loop that only sleeps to its deadlines, ns, and the
    number of cycles it missed. Like the gateway's loop, a wake-up a whole period late skips
    the missed cycles instead of catching up."""
    clock = RealTimeClock(margin_ns=margin_ns, spin=spin)
    cycles = round(seconds * 1e9 / PERIOD_NS)
    late = np.zeros(cycles, dtype=np.int64)
    start = (clock.now_ns() // PERIOD_NS + 1) * PERIOD_NS
    k = woken = missed = 0
    while k < cycles:
        deadline = start + k * PERIOD_NS
        lateness = clock.sleep_until(deadline) - deadline
        if lateness >= PERIOD_NS:
            skipped = lateness // PERIOD_NS
            missed += skipped
            k += skipped
            continue
        late[woken] = lateness
        woken += 1
        k += 1
    return late[:woken], missed


def describe(name: str, late_ns: np.ndarray, missed: int) -> tuple[str, float]:
    """One line of figures, and the p99 in µs."""
    us = late_ns / 1e3
    p50, p99, p999 = np.percentile(us, [50, 99, 99.9])
    line = (
        f"  {name:<8} lateness p50 {p50:7.1f} us  p99 {p99:7.1f} us  p99.9 {p999:7.1f} us  "
        f"max {us.max():8.1f} us  missed {missed}"
    )
    return line, float(p99)


def one_round(config: Config, seconds: float, keep: Path | None = None) -> dict[str, float]:
    """A bare loop, then the gateway; prints their lines; returns the round's figures.

    :param keep: copy the gateway's log here when its run ended early (for ``replay``).
    """
    print(f"bare loop, {seconds:g} s ...", file=sys.stderr)
    bare, bare_missed = bare_loop_like_the_gateway(seconds, config)
    print(f"psmc-hil --virtual --realtime, {seconds:g} s ...", file=sys.stderr)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "rt.mcap"
        started = time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()):
            code = run_gateway(config, RunOptions(virtual=True, realtime=True, out=out))
        wall = time.perf_counter() - started
        log = read_log(out)
        states = log.states
        if keep is not None and code != 0:
            keep.mkdir(parents=True, exist_ok=True)
            kept = keep / f"round-{time.strftime('%Y%m%dT%H%M%S')}.mcap"
            shutil.copyfile(out, kept)
            print(f"  log kept: {kept}")
    late = np.asarray(states["lateness_ns"], dtype=np.int64)
    flags = np.asarray(states["flags"])
    cycle = np.asarray(states["cycle"], dtype=np.int64)
    # Missed: commands after the next SYNC, plus the cycles a late wake-up skipped (not logged;
    # the bare loop counts those too).
    skipped = int(cycle[-1] + 1 - len(cycle)) if len(cycle) else 0
    missed = int(np.sum((flags & CycleFlag.DEADLINE_MISSED) != 0)) + skipped
    no_feedback = int(np.sum((flags & CycleFlag.FEEDBACK_MISSING) != 0))
    feedback_us = np.asarray(states["feedback_ns"], dtype=np.int64) / 1e3
    bare_line, bare_p99 = describe("bare", bare, bare_missed)
    print(bare_line)
    figures = {"code": float(code), "cycles": float(len(late))}
    if len(late):
        gw_line, gw_p99 = describe("gateway", late, missed)
        print(gw_line)
        figures["ratio"] = gw_p99 / bare_p99
    print(f"  gateway exit code {code}, {len(late)} cycles logged ({skipped} skipped after a "
          f"late wake-up), wall {wall:.1f} s")
    for _, level, name, msg in log.events:
        if level == LogLevel.FATAL or name in (SUMMARY_SOURCE, TRIP_SOURCE):
            print(f"  {name}: {msg}")  # why the run ended early; when the rig fell behind
    figures["rig_stop"] = float(any(name == TRIP_SOURCE for _, _, name, _ in log.events))
    if len(late):
        fb50, fb99 = np.percentile(feedback_us, [50, 99])
        figures["fb50"], figures["fb99"] = float(fb50), float(fb99)
        print(f"  feedback after SYNC p50 {fb50:.0f} us  p99 {fb99:.0f} us (deadline "
              f"{config.loop.feedback_deadline * 1e6:.0f} us); cycles without it: {no_feedback}")
        print(f"  ratio p99 gateway / bare: {figures['ratio']:.2f} (target <= 1.5)")
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=1)
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--config", type=Path, default=ROOT / "configs" / "virtual.yaml")
    parser.add_argument("--drives-process", action="store_true",
                        help="the drives in their own process, not hosted in the broker")
    parser.add_argument("--keep-logs", type=Path, metavar="DIR",
                        help="copy the log of each run that ended early into DIR")
    args = parser.parse_args()
    if args.drives_process:
        import psmc_hil.gateway as gateway

        gateway.RealtimeRig = functools.partial(  # type: ignore[misc]
            gateway.RealtimeRig, drives_in_broker=False)
    config = load_config(args.config, virtual=True).with_overrides(duration=args.seconds)
    print(f"real-time loop at 1 kHz, {args.seconds:g} s each, same session, {args.runs} round(s)")
    rounds = []
    for n in range(args.runs):
        print(f"round {n + 1}:")
        rounds.append(one_round(config, args.seconds, args.keep_logs))
    if args.runs < 2:
        return
    whole = sum(1 for r in rounds if r["code"] == 0)
    fb99 = [r["fb99"] for r in rounds if "fb99" in r]
    ratio = [r["ratio"] for r in rounds if "ratio" in r]
    print(f"summary of {args.runs} rounds: whole runs {whole} of {args.runs} (target >= 8 of 10); "
          f"feedback p99 median {np.median(fb99):.0f} us (runs {min(fb99):.0f}-{max(fb99):.0f}; "
          f"target <= 450); lateness ratio median {np.median(ratio):.2f} "
          f"({min(ratio):.2f}-{max(ratio):.2f}; target <= 1.5)")
    ended = [f"{r['cycles'] / 1000:.1f}" for r in rounds if r["code"] != 0]
    if ended:
        print(f"  the runs that ended early did so after (s): {', '.join(ended)}")
        rig = sum(1 for r in rounds if r["code"] != 0 and r["rig_stop"])
        print(f"  {rig} of those {len(ended)} stopped as the virtual rig had fallen behind real "
              f"time (its broker was not run: the machine)")


if __name__ == "__main__":
    main()
