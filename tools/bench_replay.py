"""Benchmark: decode an MCAP log of 1 h of 1 kHz state + 5 kHz frames to numpy.

Synthesises the log with ``McapLogger`` in lockstep mode (the gateway's own writer;
cached in the temp directory by duration, since writing 1 h takes a couple of minutes),
then times ``psmc_hil.replay.reader.read_log`` over the whole file (median of
``--repeat`` runs) and its peak memory (tracemalloc), and, as the baseline in the same
run, the ``mcap`` library's plain iterator (``make_reader(...).iter_decoded_messages``
with ``mcap_ros2``'s decoder) over the first ``--slice`` seconds of the log, scaled to the
whole duration. Prints both figures and their ratio.

Usage: ``python tools/bench_replay.py [--seconds 3600] [--slice 10] [--repeat 3] [--fresh]``
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import tempfile
import time
import tracemalloc

import can
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from psmc_hil.log.records import CycleRecord
from psmc_hil.log.writer import McapLogger
from psmc_hil.replay.reader import read_log

#: Frames per cycle: SYNC, 2 TPDO1, 2 RPDO1 (the 2-drive rig's 5 kHz).
_FRAMES = (
    ("tx", 0x080, b""),
    ("rx", 0x181, bytes(8)),
    ("rx", 0x182, bytes(8)),
    ("tx", 0x201, bytes(4)),
    ("tx", 0x202, bytes(4)),
)


def synthesise(path: str, seconds: float) -> None:
    """Write ``seconds`` of 1 kHz cycle states and 5 kHz frames with McapLogger."""
    cycles = int(seconds * 1000)
    rec = CycleRecord(2, 2)
    msgs = [(d, can.Message(arbitration_id=i, data=b, is_extended_id=False)) for d, i, b in _FRAMES]
    with McapLogger(path, n=2, m=2, channel_name="can0", mode="lockstep") as log:
        for k in range(cycles):
            t_ns = k * 1_000_000
            for j, (direction, msg) in enumerate(msgs):
                log.frame(direction, msg, t_ns + 20_000 * j)  # type: ignore[arg-type]
            s = k * 1e-3
            rec.cycle, rec.t = k, s
            rec.q = (math.sin(s), math.cos(s))
            rec.p = rec.p_d = (0.25 * math.sin(s), 0.15 * math.sin(2 * s))
            rec.tau = rec.tau_star = (k % 100 * 0.1, -k % 50 * 0.1)
            rec.position_raw = (k, -k)
            rec.statusword = (0x1237, 0x1237)
            log.state(rec, t_ns)
        stats = log.close()
    print(f"synthesised {seconds:.0f} s: {stats.bytes / 1e6:.1f} MB, {stats.chunks} chunks")


def baseline(path: str, slice_s: float) -> tuple[float, int]:
    """Seconds for mcap's iterator + mcap_ros2 decoding of the first ``slice_s`` s."""
    end = int(slice_s * 1e9)
    t0 = time.perf_counter()
    count = 0
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, _channel, _message, _decoded in reader.iter_decoded_messages(end_time=end):
            count += 1
    return time.perf_counter() - t0, count


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3600.0, help="log duration, s")
    parser.add_argument("--slice", type=float, default=10.0, help="baseline slice, s")
    parser.add_argument("--repeat", type=int, default=3, help="timed read_log runs")
    parser.add_argument("--fresh", action="store_true", help="re-synthesise the log")
    args = parser.parse_args(argv)
    path = os.path.join(tempfile.gettempdir(), f"psmc_hil_bench_{args.seconds:.0f}s.mcap")
    if args.fresh or not os.path.exists(path):
        t0 = time.perf_counter()
        synthesise(path + ".part", args.seconds)
        os.replace(path + ".part", path)
        print(f"  (writing took {time.perf_counter() - t0:.1f} s)")
    size = os.path.getsize(path)
    times = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        data = read_log(path)
        times.append(time.perf_counter() - t0)
        rows = len(data.states) + len(data.frames_rx) + len(data.frames_tx)
        del data
    tracemalloc.start()
    data = read_log(path)
    _current, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    output = data.states.nbytes + data.frames_rx.nbytes + data.frames_tx.nbytes
    print(f"file: {path} ({size / 1e6:.1f} MB), {data.report.describe()}")
    del data
    ours = statistics.median(times)
    slice_s = min(args.slice, args.seconds)
    base_s, base_count = baseline(path, slice_s)
    base_scaled = base_s * args.seconds / slice_s
    print(
        f"read_log: {ours:.2f} s median of {args.repeat} for {args.seconds:.0f} s of log "
        f"({rows / ours / 1e6:.1f} M messages/s); peak traced memory {peak / 1e6:.0f} MB "
        f"for {output / 1e6:.0f} MB of arrays ({peak / max(output, 1):.2f}×)"
    )
    print(
        f"baseline mcap iter_decoded_messages + mcap_ros2: {base_s:.2f} s for {slice_s:.0f} s "
        f"({base_count} messages) → {base_scaled:.0f} s scaled to {args.seconds:.0f} s"
    )
    print(f"speed-up: {base_scaled / ours:.0f}× (target: read_log ≤ 10 s for 3600 s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
