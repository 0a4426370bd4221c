"""Benchmark: a 1 kHz real-time loop with the MCAP logger attached, the writer in a thread of
the loop's process against the writer in its own process, with a busy process pinned to the
loop's CPU; side by side in the same run.

The loop is the bare loop of ``tools/bench_realtime.py`` (the gateway's RealTimeClock sleeping
to absolute deadlines, a cycle a whole period late skips the missed cycles) plus the
gateway's logging load per cycle: 5 CAN frames and one cycle state into a real-time
``McapLogger`` (``writer="thread"`` or ``"process"``). The loop thread is pinned to the first
CPU this process may use, with SCHED_FIFO when permitted (as ``loop.priority`` does), the
interpreter's switch interval at the gateway's real-time 200 µs; a ``while True: pass``
process is pinned to the same CPU. The writer (thread or process) is not pinned, as in the
gateway. Rounds alternate thread, process, thread, ...; each prints lateness (wake-up minus
deadline) and compute (wake-up to the end of the cycle's logging) p50/p99/p99.9, missed cycles
and log drops; the summary gives the medians over the rounds and the ratio process / thread.

Usage: ``python tools/bench_writer_isolation.py [--seconds 10] [--rounds 3] [--no-busy]``
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import can
import numpy as np

from psmc_hil.clock import RealTimeClock
from psmc_hil.log.records import CycleRecord
from psmc_hil.log.writer import McapLogger
from psmc_hil.process_settings import switch_interval
from psmc_hil.rtos import pin_cpu, set_fifo_priority

PERIOD_NS = 1_000_000
FIGURES = ("late_p50", "late_p99", "late_p999", "compute_p50", "compute_p99", "compute_p999")


def run_round(
    writer: str, seconds: float, cpu: int, allowed: set[int], out: Path
) -> dict[str, float]:
    """One real-time run of ``seconds`` with the logger's writer in a ``writer``."""
    logger = McapLogger(out, n=2, m=2, channel_name="bench", mode="realtime", writer=writer)  # type: ignore[arg-type]
    pinned, _ = pin_cpu(cpu)  # the loop's thread only (as the gateway's loop.cpu)
    fifo, _ = set_fifo_priority(50)
    clock = RealTimeClock()
    frames = [
        can.Message(arbitration_id=0x80, data=b"", is_extended_id=False),
        can.Message(arbitration_id=0x201, data=bytes(4), is_extended_id=False),
        can.Message(arbitration_id=0x202, data=bytes(4), is_extended_id=False),
        can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=False),
        can.Message(arbitration_id=0x182, data=bytes(8), is_extended_id=False),
    ]
    rec = CycleRecord(2, 2)
    cycles = round(seconds * 1e9 / PERIOD_NS)
    late = np.zeros(cycles, dtype=np.int64)
    compute = np.zeros(cycles, dtype=np.int64)
    start = (clock.now_ns() // PERIOD_NS + 1) * PERIOD_NS
    k = woken = missed = 0
    with switch_interval(2e-4):
        while k < cycles:
            deadline = start + k * PERIOD_NS
            woke = clock.sleep_until(deadline)
            lateness = woke - deadline
            if lateness >= PERIOD_NS:
                skipped = lateness // PERIOD_NS
                missed += skipped
                k += skipped
                continue
            for direction, frame in zip("ttrrt", frames, strict=True):
                logger.frame("tx" if direction == "t" else "rx", frame, woke)
            rec.cycle = k
            rec.t = k * 1e-3
            logger.state(rec, woke)
            late[woken] = lateness
            compute[woken] = clock.now_ns() - woke
            woken += 1
            k += 1
    if fifo:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    # unpinned again: the next round's writer thread (or the forkserver) must not inherit it
    os.sched_setaffinity(0, allowed)
    stats = logger.close()
    late_us, compute_us = late[:woken] / 1e3, compute[:woken] / 1e3
    return {
        "late_p50": float(np.percentile(late_us, 50)),
        "late_p99": float(np.percentile(late_us, 99)),
        "late_p999": float(np.percentile(late_us, 99.9)),
        "compute_p50": float(np.percentile(compute_us, 50)),
        "compute_p99": float(np.percentile(compute_us, 99)),
        "compute_p999": float(np.percentile(compute_us, 99.9)),
        "missed": float(missed),
        "drops": float(stats.dropped_total),
        "pinned": float(pinned),
        "fifo": float(fifo),
    }


def _line(name: str, r: dict[str, float]) -> str:
    return (
        f"{name:8s} lateness p50 {r['late_p50']:7.1f} p99 {r['late_p99']:7.1f} "
        f"p99.9 {r['late_p999']:7.1f} us | compute p50 {r['compute_p50']:6.1f} "
        f"p99 {r['compute_p99']:7.1f} p99.9 {r['compute_p999']:7.1f} us | "
        f"missed {r['missed']:.0f} drops {r['drops']:.0f}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--no-busy", action="store_true", help="no busy process on the CPU")
    args = parser.parse_args()
    allowed = os.sched_getaffinity(0)
    cpu = min(allowed)
    busy = None
    if not args.no_busy:
        busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
        os.sched_setaffinity(busy.pid, {cpu})
    results: dict[str, list[dict[str, float]]] = {"thread": [], "process": []}
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for i in range(args.rounds):
                for writer in ("thread", "process"):
                    out = Path(tmp) / f"{writer}{i}.mcap"
                    r = run_round(writer, args.seconds, cpu, allowed, out)
                    results[writer].append(r)
                    print(f"round {i + 1} {_line(writer, r)}", flush=True)
    finally:
        if busy is not None:
            busy.kill()
            busy.wait()
    first = results["thread"][0]
    print(
        f"loop pinned to CPU {cpu}: {bool(first['pinned'])}, SCHED_FIFO: {bool(first['fifo'])}, "
        f"busy process on it: {busy is not None}; {args.rounds} rounds of {args.seconds:g} s; "
        f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}"
    )
    medians = {
        w: {key: statistics.median(r[key] for r in rs) for key in rs[0]}
        for w, rs in results.items()
    }
    for writer in ("thread", "process"):
        print(f"median   {_line(writer, medians[writer])}")
    ratios = "  ".join(
        f"{key} {medians['process'][key] / medians['thread'][key]:.2f}"
        for key in FIGURES
        if medians["thread"][key] > 0
    )
    print(f"ratio process / thread: {ratios}")


if __name__ == "__main__":
    main()
