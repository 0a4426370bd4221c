"""Benchmark: the log ring's put and take per message (``psmc_hil.log.ring``), this tree's code
against an earlier revision's, both in this process, alternated: both from source, and with
``--compiled`` both compiled by mypyc (as the install compiles the ring) into a temporary folder.

The messages are a lockstep cycle's: seven ``/can/rx`` frames and one ``/psmc/state`` record,
packed by the log's encoders. A round puts a cycle's eight entries, then takes them (for this
tree also copied to bytes, as the writer does for the file: the take is a view) and releases;
the figure is the median over batches of the time per message, put plus take, µs.

Usage: ``python tools/bench_ring.py [--base 4deaee8] [--batches 31] [--cycles 2000]
[--compiled]``
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import ModuleType
from typing import Any

import can

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from psmc_hil.log.cdr import CycleStateEncoder, FrameEncoder  # noqa: E402
from psmc_hil.log.records import CycleRecord  # noqa: E402


def _load(sources: dict[str, str], folder: Path, compiled: bool) -> list[ModuleType]:
    """Each ``{name: source}`` as a module of its own, from source or compiled by mypyc."""
    for name, source in sources.items():
        (folder / f"{name}.py").write_text(source)
    if compiled:
        subprocess.run([sys.executable, "-m", "mypyc", *(f"{n}.py" for n in sources)],
                       cwd=folder, check=True, capture_output=True)
        sys.path.insert(0, str(folder))
        return [importlib.import_module(name) for name in sources]
    modules = []
    for name in sources:
        spec = importlib.util.spec_from_file_location(name, folder / f"{name}.py")
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module  # dataclasses and annotations look it up
        spec.loader.exec_module(module)
        modules.append(module)
    return modules


def _sides(module: ModuleType) -> tuple[Any, Any]:
    """A producer and a consumer on a new 16 MiB ring of ``module`` (either API)."""
    if hasattr(module, "map_ring"):
        fd, capacity = module.create(16 << 20)
        mapping = module.map_ring(fd, capacity)
        os.close(fd)
    else:
        path, capacity = module.create(16 << 20)
        mapping = module.open_ring(path, capacity)
        module.unlink(path)
    return module.RingProducer(mapping, 65536), module.RingConsumer(mapping)


def _cycle() -> list[bytes]:
    frames = FrameEncoder("vcan0")
    states = CycleStateEncoder(2, 2, "vcan0")
    msg = can.Message(arbitration_id=0x181, data=bytes(range(8)), is_extended_id=False)
    return [frames.record(1, k, 1_000_000, msg) for k in range(7)] + [
        states.record(3, 1, 1_000_000, CycleRecord(2, 2))
    ]


def us_per_message(module: ModuleType, cycles: int, batches: int) -> float:
    """Median over batches of put + take (+ the copy of a view) per message, µs."""
    producer, consumer = _sides(module)
    entries = _cycle()
    copy = hasattr(module, "map_ring")  # this tree's take is a view: the writer copies it
    put, take, release = producer.try_put, consumer.take, consumer.release
    times = []
    for _ in range(batches):
        start = time.perf_counter_ns()
        for _ in range(cycles):
            for data in entries:
                put(0, 1, 5, data)
            for _ in entries:
                entry = take()
                if copy:
                    bytes(entry[3])
            release()
        times.append((time.perf_counter_ns() - start) / (cycles * len(entries)) / 1e3)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", default="4deaee8", help="the earlier revision (git)")
    parser.add_argument("--batches", type=int, default=31)
    parser.add_argument("--cycles", type=int, default=2000)
    parser.add_argument("--compiled", action="store_true", help="both compiled by mypyc")
    args = parser.parse_args()
    old_source = subprocess.run(
        ["git", "-C", str(ROOT), "show", f"{args.base}:psmc_hil/log/ring.py"],
        check=True, capture_output=True, text=True,
    ).stdout
    here_source = (ROOT / "psmc_hil" / "log" / "ring.py").read_text()
    with tempfile.TemporaryDirectory() as tmp:
        old, new = _load(
            {"ring_base": old_source, "ring_here": here_source}, Path(tmp), args.compiled
        )
        figures: dict[str, list[float]] = {"base": [], "here": []}
        for _ in range(3):
            figures["base"].append(us_per_message(old, args.cycles, args.batches))
            figures["here"].append(us_per_message(new, args.cycles, args.batches))
    base, here = statistics.median(figures["base"]), statistics.median(figures["here"])
    kind = "compiled" if args.compiled else "from source"
    print(f"ring put + take per message, {kind}: {args.base} {base:.3f} us, "
          f"this tree {here:.3f} us; ratio {here / base:.2f}")


if __name__ == "__main__":
    main()
