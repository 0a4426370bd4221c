"""Benchmark: the virtual rig in lockstep, 9 simulated seconds at 1 kHz.

Two simulated drives and the plant on one medium; a minimal master on a ``VirtualBus`` sends
SYNC, reads both TPDOs, and sends two RPDOs (controlword + target torque) every 1 ms. The
torque is a 1 Hz cosine of 300 ‰ plus a joint PD hold on the reported position, so the plant
keeps moving (friction breaks away) and stays in its workspace. The drives are brought up with
raw frames (NMT start, an expedited SDO for mode 10, then the controlword sequence
0x06 → 0x07 → 0x0F in the RPDOs). The baseline is the same master sending the same frames
with no drives attached (torque from a position that never changes). Prints medians of
several runs: wall time, real-time factor (target ≥ 10×) and the ratio rig / baseline.

Usage: ``python tools/bench_rig.py [--seconds 9] [--repeat 3]``
"""

from __future__ import annotations

import argparse
import math
import statistics
import struct
import time

import can

from virtual_bus.bus import VirtualBus
from virtual_bus.medium import Medium
from virtual_bus.rig import Rig
from virtual_bus.spec import RigSpec

PERIOD_NS = 1_000_000
KP = 0.004  # ‰ per increment (≈ 25 N·m at 0.05 rad)
KD = 0.1  # ‰ per increment/ms
LIMIT = 450  # ‰
NODES = (1, 2)
JOINT = {"counts_per_rev": 131072, "gear_ratio": 100, "sign": 1, "offset": 0.0, "torque_limit": 30}
CONFIG = {"joints": [{"node_id": n, **JOINT} for n in NODES], "rig": {}}


def _frame(can_id: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=False)


def run(seconds: float, with_rig: bool) -> tuple[float, int]:
    """One lockstep run; returns (wall time in s, TPDOs received)."""
    medium = Medium(name="bench")
    rig = Rig.build(medium, RigSpec.from_config_mapping(CONFIG)) if with_rig else None
    bus = VirtualBus(channel="bench", medium=medium)
    bus.send(_frame(0x000, b"\x01\x00"))
    for node in NODES:
        bus.send(_frame(0x600 + node, struct.pack("<BHBb3x", 0x2F, 0x6060, 0, 10)))
    sync = _frame(0x80, b"")
    rpdos = {n: _frame(0x200 + n, bytes(4)) for n in NODES}
    start = {n: 0 for n in NODES}
    last = {n: 0 for n in NODES}
    previous = {n: 0 for n in NODES}
    seen: set[int] = set()
    cycles = round(seconds * 1e9 / PERIOD_NS)
    received = 0
    t = PERIOD_NS
    begin = time.perf_counter()
    for k in range(cycles):
        medium.advance_to(t)
        while bus.recv(0) is not None:  # SDO replies, heartbeats: whatever is pending
            pass
        bus.send(sync)
        if rig is not None:
            for _ in NODES:
                msg = bus.recv(0)
                if msg is not None and 0x181 <= msg.arbitration_id <= 0x182:
                    received += 1
                    node = msg.arbitration_id - 0x180
                    position = struct.unpack_from("<i", msg.data, 2)[0]
                    if node not in seen:
                        seen.add(node)
                        start[node] = last[node] = position
                    previous[node], last[node] = last[node], position
        controlword = 0x06 if k < 2 else 0x07 if k < 4 else 0x0F
        wave = 300.0 * math.cos(2 * math.pi * k / 1000)
        for node in NODES:
            error = last[node] - start[node]
            permille = wave - KP * error - KD * (last[node] - previous[node])
            permille = max(-LIMIT, min(LIMIT, round(permille)))
            struct.pack_into("<Hh", rpdos[node].data, 0, controlword, permille)
            bus.send(rpdos[node])
        t += PERIOD_NS
    medium.advance_to(t)
    wall = time.perf_counter() - begin
    bus.shutdown()
    if rig is not None:
        rig.close()
    medium.close()
    return wall, received


def main() -> None:
    """Run the benchmark and print its figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=9.0, help="simulated s per run")
    parser.add_argument("--repeat", type=int, default=3, help="runs of each kind")
    args = parser.parse_args()
    rig_walls, base_walls = [], []
    tpdos = 0
    for _ in range(args.repeat):
        base_walls.append(run(args.seconds, with_rig=False)[0])
        wall, tpdos = run(args.seconds, with_rig=True)
        rig_walls.append(wall)
    rig_wall = statistics.median(rig_walls)
    base_wall = statistics.median(base_walls)
    cycles = round(args.seconds * 1e9 / PERIOD_NS)
    print(f"lockstep rig, {args.seconds:g} s simulated, {cycles} cycles, 2 drives + plant")
    print(f"  TPDOs received by the master: {tpdos} (expected {2 * cycles})")
    print(
        f"  rig:      wall {rig_wall:.3f} s (median of {args.repeat}), "
        f"real-time factor {args.seconds / rig_wall:.1f}x (target >= 10x)"
    )
    print(
        f"  baseline: wall {base_wall:.3f} s (same master frames, no drives), "
        f"real-time factor {args.seconds / base_wall:.1f}x"
    )
    print(f"  ratio rig / baseline: {rig_wall / base_wall:.2f}")


if __name__ == "__main__":
    main()
