"""Benchmark: a real-time run's time from its command to its first cycle, with the log writer's
forkserver started ahead (``psmc_hil.log.writer_host.start_server``, overlapping the rig's start)
against the same run without it, alternated in the same session.

Each run is ``psmc-hil run --virtual --realtime --config configs/virtual-realtime.yaml
--duration D`` in its own process (a fresh process starts its forkserver afresh); the time is
the first ``/psmc/state`` stamp (real time: wall clock) minus the wall clock just before the
process was started. A run that trips early still had its first cycle and counts.

Usage: ``python tools/bench_first_cycle.py [--repeat 5] [--duration 0.5]``
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from psmc_hil.replay.reader import read_log  # noqa: E402

#: The CLI, with the early start switched off for the baseline.
_RUN = (
    "import sys, psmc_hil.gateway as g\n"
    "if sys.argv.pop(1) == 'late': g.start_log_writer = lambda: None\n"
    "from psmc_hil.cli import main\n"
    "sys.exit(main())\n"
)


def first_cycle_s(early: bool, duration: float, out: Path) -> float:
    """Seconds from starting the command to the first cycle's stamp."""
    cmd = [sys.executable, "-c", _RUN, "early" if early else "late", "run", "--virtual",
           "--realtime", "--config", str(ROOT / "configs" / "virtual-realtime.yaml"),
           "--duration", str(duration), "--out", str(out), "--force", "-qq"]
    start = time.time_ns()
    subprocess.run(cmd, check=False, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    stamps = read_log(out).states["stamp_ns"]
    if not len(stamps):
        raise SystemExit("a run logged no cycle")
    return (int(stamps[0]) - start) / 1e9


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--duration", type=float, default=0.5)
    args = parser.parse_args()
    times: dict[bool, list[float]] = {False: [], True: []}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeat):
            for early in (False, True):
                times[early].append(first_cycle_s(early, args.duration, Path(tmp) / "r.mcap"))
                print(f"run {i} {'early' if early else 'late ':<5} first cycle after "
                      f"{times[early][-1]:.3f} s", flush=True)
    late, early = statistics.median(times[False]), statistics.median(times[True])
    print(f"median time to the first cycle: forkserver started ahead {early:.3f} s, "
          f"at the writer's start {late:.3f} s; ratio {early / late:.2f}")


if __name__ == "__main__":
    main()
