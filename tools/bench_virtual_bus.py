"""Benchmark: send -> receive of one frame in-process, ours vs python-can's ``virtual``.

Both buses are measured in the same run, alternating in rounds, receiving in the sending
thread: ``virtual_bus`` on a lockstep medium (the frame is arbitrated, timed and delivered
with its end-of-frame timestamp), python-can's ``virtual`` interface as the baseline.
Prints the median µs per send+recv of each and the ratio ours / baseline (target <= 1.0).

Usage: ``python tools/bench_virtual_bus.py [--repeats N] [--rounds R]``
"""

from __future__ import annotations

import argparse
import statistics
import time

import can


def _measure(tx: can.BusABC, rx: can.BusABC, msg: can.Message, repeats: int) -> list[float]:
    samples = []
    clock = time.perf_counter_ns
    send = tx.send
    recv = rx.recv
    for _ in range(repeats):
        t0 = clock()
        send(msg)
        got = recv(1.0)
        samples.append((clock() - t0) / 1000)
        if got is None:
            raise RuntimeError(f"{tx.channel_info}: frame lost")
    return samples


def main() -> int:
    """Run the benchmark and print the figures; returns the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5000, help="frames per round")
    parser.add_argument("--rounds", type=int, default=7, help="alternating rounds")
    args = parser.parse_args()

    msg = can.Message(arbitration_id=0x181, is_extended_id=False,
                      data=bytes([0x37, 0x12, 0x10, 0x27, 0x00, 0x00, 0xE8, 0x03]))
    ours_tx = can.Bus(interface="virtual_bus", channel="bench-ours")
    ours_rx = can.Bus(interface="virtual_bus", channel="bench-ours")
    base_tx = can.Bus(interface="virtual", channel="bench-base")
    base_rx = can.Bus(interface="virtual", channel="bench-base")
    ours: list[float] = []
    base: list[float] = []
    try:
        _measure(ours_tx, ours_rx, msg, 500)  # warm-up
        _measure(base_tx, base_rx, msg, 500)
        for _ in range(args.rounds):
            ours += _measure(ours_tx, ours_rx, msg, args.repeats)
            base += _measure(base_tx, base_rx, msg, args.repeats)
    finally:
        for bus in (ours_tx, ours_rx, base_tx, base_rx):
            bus.shutdown()
    m_ours = statistics.median(ours)
    m_base = statistics.median(base)
    print(f"virtual_bus (lockstep, arbitrated, timed): {m_ours:.2f} µs median send->recv")
    print(f"python-can virtual (baseline):             {m_base:.2f} µs median send->recv")
    print(f"ratio ours/baseline: {m_ours / m_base:.2f} (target <= 1.0)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
