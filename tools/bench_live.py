"""Benchmark: the real-time loop's lateness with the live view served and a client subscribed to
every topic, against the same run without ``--live`` (issue 13: ratio of the p99 ≤ 1.1).

Alternates the two kinds of run (``psmc-hil run --virtual --realtime``, each in its own
process) ``--repeat`` times; the client (tests/live_client.py, the Foxglove WebSocket protocol)
reads everything as it comes. Prints per run the lateness p50/p99 (µs, from the log's
``/psmc/state``), the cycles logged and the exit code, then the medians of the p99 and their
ratio over the runs that ended whole (exit 0), and over the runs that logged at least
``--min-cycles`` cycles before a safe stop (on this machine most real-time runs trip early:
issue 13).

Usage: ``python tools/bench_live.py [--repeat 3] [--duration 10]
[--config configs/virtual-realtime.yaml]``
"""

from __future__ import annotations

import argparse
import re
import statistics
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

from live_client import LiveClient  # noqa: E402

from psmc_hil.replay.reader import read_log  # noqa: E402

TOPICS = ["/can/rx", "/can/tx", "/psmc/state", "/events"]


def _client(url: str, counted: list[int]) -> None:
    with LiveClient(url) as client:
        client.read_advertisements(len(TOPICS))
        client.subscribe(TOPICS)
        counted.append(client.drain())


def one_run(config: str, duration: float, out: Path, live: bool) -> tuple[int, np.ndarray, int]:
    """(exit code, lateness per cycle in ns, messages the client got) of one run."""
    cmd = [sys.executable, "-m", "psmc_hil", "run", "--virtual", "--realtime", "--config",
           config, "--duration", str(duration), "--out", str(out), "--force"]
    if live:
        cmd += ["--live", "0"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    assert proc.stdout is not None
    counted: list[int] = []
    reader = None
    for line in proc.stdout:
        found = re.search(r"live view: (ws://\S+) ", line)
        if found:
            reader = threading.Thread(target=_client, args=(found.group(1), counted))
            reader.start()
            break
    proc.communicate()
    if reader is not None:
        reader.join()
    states = read_log(out).states
    return proc.returncode, np.asarray(states["lateness_ns"], dtype=np.int64), sum(counted)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--duration", type=float, default=10.0)
    parser.add_argument("--config", default=str(ROOT / "configs" / "virtual-realtime.yaml"))
    parser.add_argument("--min-cycles", type=int, default=1000)
    args = parser.parse_args()
    p99: dict[bool, list[float]] = {False: [], True: []}
    long_p99: dict[bool, list[float]] = {False: [], True: []}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeat):
            for live in (False, True):
                code, late, got = one_run(args.config, args.duration, Path(tmp) / "r.mcap", live)
                q50, q99 = (np.percentile(late, [50, 99]) / 1e3) if late.size else (0.0, 0.0)
                name = "live" if live else "plain"
                print(f"run {i} {name:<5} exit {code}  cycles {late.size:6d}  lateness p50 "
                      f"{q50:7.1f} us  p99 {q99:7.1f} us" + (f"  client got {got}" if live else ""))
                if code == 0:
                    p99[live].append(float(q99))
                if late.size >= args.min_cycles:
                    long_p99[live].append(float(q99))
    _ratio("whole runs", p99)
    _ratio(f"runs of >= {args.min_cycles} cycles", long_p99)


def _ratio(what: str, p99: dict[bool, list[float]]) -> None:
    if not (p99[False] and p99[True]):
        print(f"{what}: not enough for a ratio")
        return
    plain, live = statistics.median(p99[False]), statistics.median(p99[True])
    print(f"{what}: median lateness p99 plain {plain:.1f} us ({len(p99[False])}), "
          f"live {live:.1f} us ({len(p99[True])}); ratio live / plain {live / plain:.2f}")


if __name__ == "__main__":
    main()
