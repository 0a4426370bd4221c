"""How often this machine stops running a real-time thread: one spinning probe per CPU.

Each probe is a process pinned to one CPU, under SCHED_FIFO where permitted (the priority of
``configs/virtual-realtime.yaml``'s loop), that reads ``time.monotonic_ns()`` in a loop for
5 ms, sleeps 0.5 ms (so that real-time throttling, 95 % of each second, never cuts in) and
notes every gap of 200 µs or more between two readings: time the CPU was not given to it
(the host of a virtual machine running something else, an interrupt, a task above it). Per
CPU it prints the gaps of 1 ms or more and of 2.5 ms or more (a stall that long on the
broker's CPU is three cycles without feedback at 1 kHz: a ``feedback_missing`` safe stop),
the longest, the share of the time lost, and the steal time ``/proc/stat`` counted meanwhile.
Run it before a real-time benchmark: a machine that loses milliseconds here cannot hold a
1 kHz loop, whatever the code does (README "Performance").

Usage: ``python tools/machine_stalls.py [--seconds 10]``
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import time

GAP_NS = 200_000
SPIN_NS = 5_000_000
REST_S = 0.0005
PRIORITY = 50


def probe(cpu: int, seconds: float, out: multiprocessing.Queue) -> None:  # type: ignore[type-arg]
    """Spin on ``cpu`` for ``seconds``; put ``(cpu, gaps in ns, ns spun, fifo)`` on ``out``."""
    os.sched_setaffinity(0, {cpu})
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(PRIORITY))
        fifo = True
    except (PermissionError, OSError):
        fifo = False
    gaps: list[int] = []
    spun = 0
    now = time.monotonic_ns
    end = now() + round(seconds * 1e9)
    while True:
        start = prev = now()
        if start >= end:
            break
        while prev - start < SPIN_NS:
            t = now()
            if t - prev >= GAP_NS:
                gaps.append(t - prev)
            prev = t
        spun += prev - start
        time.sleep(REST_S)
    out.put((cpu, gaps, spun, fifo))


def steal_ticks() -> dict[int, int]:
    """Steal time per CPU from ``/proc/stat``, in USER_HZ ticks (empty where not readable)."""
    ticks: dict[int, int] = {}
    try:
        with open("/proc/stat", encoding="ascii") as f:
            for line in f:
                name, *fields = line.split()
                if name.startswith("cpu") and name != "cpu" and len(fields) >= 8:
                    ticks[int(name[3:])] = int(fields[7])
    except OSError:
        pass
    return ticks


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    args = parser.parse_args()
    cpus = sorted(os.sched_getaffinity(0))
    hz = os.sysconf("SC_CLK_TCK")
    results: multiprocessing.Queue = multiprocessing.Queue()  # type: ignore[type-arg]
    before = steal_ticks()
    procs = [
        multiprocessing.Process(target=probe, args=(cpu, args.seconds, results)) for cpu in cpus
    ]
    for p in procs:
        p.start()
    got = sorted(results.get() for _ in procs)
    for p in procs:
        p.join()
    after = steal_ticks()
    print(f"machine stalls, {args.seconds:g} s, one probe per CPU (5 ms spin, 0.5 ms rest):")
    for cpu, gaps, spun, fifo in got:
        lost = sum(gaps)
        steal = (after.get(cpu, 0) - before.get(cpu, 0)) / hz
        print(
            f"  cpu{cpu} ({'SCHED_FIFO' if fifo else 'normal'}): gaps >= 1 ms "
            f"{sum(g >= 1_000_000 for g in gaps)}, >= 2.5 ms {sum(g >= 2_500_000 for g in gaps)}, "
            f"longest {max(gaps, default=0) / 1e6:.2f} ms, lost {100 * lost / max(spun, 1):.1f} % "
            f"of the spin; /proc/stat steal {steal:.2f} s"
        )


if __name__ == "__main__":
    main()
