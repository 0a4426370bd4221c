"""Benchmark: µs per cycle to decode two TPDO1 frames and encode two RPDO1 frames.

Three figures, measured in the same run (medians over repeated batches):

- ``codec``: :mod:`drivers.cia402.codec` alone (struct unpack / pack_into);
- ``driver``: the per-drive cyclic path the gateway runs (``Cia402Drive.on_tpdo1``:
  decode, unit conversion with wrap tracking, state checks; ``Cia402Drive.encode``:
  controlword, clamp, ‰ conversion, pack);
- ``canopen`` (baseline): the ``canopen`` library's own PDO path on the same frames —
  ``PdoMap.on_message`` then ``.raw`` of each mapped variable for the TPDOs, ``.raw =``
  of each variable then ``PdoMap.data`` for the RPDOs.

Run: ``/tmp/venv/bin/python tools/bench_codec.py [--batches 41] [--cycles 2000]``.
"""

from __future__ import annotations

import argparse
import statistics
import struct
import time
from collections.abc import Callable

import canopen

from cia402 import objects
from drivers.cia402 import codec
from drivers.cia402.dictionary import builtin_dictionary
from drivers.cia402.drive import Cia402Drive, Counters, Feedback, Health
from drivers.cia402.settings import DriveSettings, JointConfig
from drivers.cia402.units import JointUnits

NODES = (1, 2)
FRAMES = {node: struct.pack("<Hih", 0x0237, 123456 * node, -50 * node) for node in NODES}


class _NoEvents:
    def event(self, level: int, name: str, text: str) -> None:
        """Discard (the benchmark's frames cause no events)."""


def _median_us(cycle: Callable[[], None], batches: int, cycles: int) -> float:
    samples = []
    for _ in range(batches):
        start = time.perf_counter_ns()
        for _ in range(cycles):
            cycle()
        samples.append((time.perf_counter_ns() - start) / cycles / 1e3)
    return statistics.median(samples)


def codec_cycle() -> Callable[[], None]:
    """The bare codec: two decodes and two encodes."""
    frame_a, frame_b = FRAMES[1], FRAMES[2]
    out_a, out_b = bytearray(4), bytearray(4)
    decode, encode = codec.decode_tpdo1, codec.encode_rpdo1

    def cycle() -> None:
        decode(frame_a)
        decode(frame_b)
        encode(0x000F, 100, out_a)
        encode(0x000F, -100, out_b)

    return cycle


def driver_cycle() -> Callable[[], None]:
    """The driver's per-drive path: feedback in, torque command out, for two drives."""
    feedback, counters = Feedback(2), Counters()
    stops: list[Health] = []
    drives = [
        Cia402Drive(
            i,
            JointConfig(f"j{node}", node, 131072, 100.0, 1, 0.0, 30.0),
            JointUnits(131072, 100.0, 1, 0.0, 1270),
            DriveSettings(),
            feedback,
            counters,
            _NoEvents(),
            stops.append,
        )
        for i, node in enumerate(NODES)
    ]
    drive_a, drive_b = drives
    frame_a, frame_b = FRAMES[1], FRAMES[2]
    t_ns = 1_000_000

    def cycle() -> None:
        feedback.begin_cycle()
        drive_a.on_tpdo1(frame_a, t_ns)
        drive_b.on_tpdo1(frame_b, t_ns)
        drive_a.encode(12.0, t_ns)
        drive_b.encode(-12.0, t_ns)

    return cycle


def canopen_cycle() -> Callable[[], None]:
    """The baseline: canopen's PdoMap decode and encode of the same frames."""
    network = canopen.Network()
    tpdos, rpdos = [], []
    for node_id in NODES:
        node = canopen.RemoteNode(node_id, builtin_dictionary())
        network.add_node(node)
        tpdo = node.tpdo[1]
        tpdo.clear()
        for var in objects.TPDO1_ENTRIES:
            tpdo.add_variable(var.index, var.subindex)
        tpdo.cob_id = objects.COB_TPDO1 + node_id
        rpdo = node.rpdo[1]
        rpdo.clear()
        for var in objects.RPDO1_ENTRIES:
            rpdo.add_variable(var.index, var.subindex)
        rpdo.cob_id = objects.COB_RPDO1 + node_id
        tpdos.append(tpdo)
        rpdos.append(rpdo)
    (tpdo_a, tpdo_b), (rpdo_a, rpdo_b) = tpdos, rpdos
    tvars = [[tpdo[i] for i in range(3)] for tpdo in tpdos]
    rvars = [[rpdo[i] for i in range(2)] for rpdo in rpdos]
    frame_a, frame_b = bytearray(FRAMES[1]), bytearray(FRAMES[2])
    cob_a, cob_b = tpdo_a.cob_id, tpdo_b.cob_id

    def decode(tpdo: canopen.pdo.PdoMap, cob: int, frame: bytearray, variables: list) -> None:
        tpdo.on_message(cob, frame, 0.0)
        for var in variables:
            _ = var.raw

    def encode(rpdo: canopen.pdo.PdoMap, variables: list, torque: int) -> None:
        variables[0].raw = 0x000F
        variables[1].raw = torque
        _ = rpdo.data

    def cycle() -> None:
        decode(tpdo_a, cob_a, frame_a, tvars[0])
        decode(tpdo_b, cob_b, frame_b, tvars[1])
        encode(rpdo_a, rvars[0], 100)
        encode(rpdo_b, rvars[1], -100)

    return cycle


def main() -> None:
    """Print the three medians and the ratios to the canopen baseline."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, default=41)
    parser.add_argument("--cycles", type=int, default=2000)
    args = parser.parse_args()
    cycles = {"codec": codec_cycle(), "driver": driver_cycle(), "canopen": canopen_cycle()}
    medians = {name: 0.0 for name in cycles}
    # interleave the three so that machine noise hits them alike
    samples: dict[str, list[float]] = {name: [] for name in cycles}
    for _ in range(args.batches):
        for name, cycle in cycles.items():
            samples[name].append(_median_us(cycle, 1, args.cycles))
    for name in cycles:
        medians[name] = statistics.median(samples[name])
    base = medians["canopen"]
    print(
        "per cycle: decode 2 × TPDO1 + encode 2 × RPDO1 (median of "
        f"{args.batches} batches × {args.cycles} cycles)"
    )
    print(f"  codec    {medians['codec']:8.2f} µs   ratio to canopen {medians['codec'] / base:.3f}")
    print(
        f"  driver   {medians['driver']:8.2f} µs   ratio to canopen {medians['driver'] / base:.3f}"
    )
    print(f"  canopen  {base:8.2f} µs   (baseline: PdoMap.on_message + .raw, .raw= + .data)")


if __name__ == "__main__":
    main()
