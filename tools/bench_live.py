"""Benchmark: the real-time loop's lateness with the live view served and a client subscribed to
every topic, against the same run without ``--live`` (issue 13: ratio of the p99 ≤ 1.1).

Alternates the two kinds of run (``psmc-hil run --virtual --realtime``, each in its own
process; the live view's server runs in the log writer's process) ``--repeat`` times; the
client (tests/live_client.py, the Foxglove WebSocket protocol) reads everything as it comes.
Prints per run the exit code, the cycles logged, the lateness p50/p99 of the window below (µs,
from the log's ``/psmc/state``) and the messages the client got, then the medians of the p99
and their ratio over two sets of runs, each compared on equal terms:

- whole runs (exit 0), the lateness of every cycle;
- every run that reached the window's end, whether or not it tripped later: cycles
  ``--skip`` to ``--skip + --window`` (the start-up transient left out, the same cycles in
  every run). A real-time run on this machine may trip early (issue 13); a run that trips
  before the window's end is listed and left out, so the figure never mixes run lengths.

A live run whose client got no message did not measure the live view and is left out too.
Lockstep is no substitute: its lateness is simulated time, the same with and without a client.

Usage: ``python tools/bench_live.py [--repeat 3] [--duration 10] [--skip 100] [--window 2000]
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
    parser.add_argument("--skip", type=int, default=100, help="start-up cycles left out")
    parser.add_argument("--window", type=int, default=2000, help="cycles compared")
    args = parser.parse_args()
    end = args.skip + args.window
    whole: dict[bool, list[float]] = {False: [], True: []}
    window: dict[bool, list[float]] = {False: [], True: []}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeat):
            for live in (False, True):
                code, late, got = one_run(args.config, args.duration, Path(tmp) / "r.mcap", live)
                measured = not live or got > 0
                part = late[args.skip : end] if late.size >= end else late[:0]
                q50, q99 = (np.percentile(part, [50, 99]) / 1e3) if part.size else (0.0, 0.0)
                name = "live" if live else "plain"
                print(f"run {i} {name:<5} exit {code}  cycles {late.size:6d}  window p50 "
                      f"{q50:7.1f} us  p99 {q99:7.1f} us"
                      + ("" if part.size else "  (tripped before the window's end)")
                      + (f"  client got {got}" if live else ""), flush=True)
                if code == 0 and late.size and measured:
                    whole[live].append(float(np.percentile(late, 99) / 1e3))
                if part.size and measured:
                    window[live].append(float(q99))
    _ratio("whole runs, every cycle", whole)
    _ratio(f"runs that reached cycle {end}, cycles {args.skip}-{end}", window)


def _ratio(what: str, p99: dict[bool, list[float]]) -> None:
    if not (p99[False] and p99[True]):
        print(f"{what}: not enough for a ratio")
        return
    plain, live = statistics.median(p99[False]), statistics.median(p99[True])
    print(f"{what}: median lateness p99 plain {plain:.1f} us ({len(p99[False])}), "
          f"live {live:.1f} us ({len(p99[True])}); ratio live / plain {live / plain:.2f}")


if __name__ == "__main__":
    main()
