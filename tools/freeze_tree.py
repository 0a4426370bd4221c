"""Run a command while its whole process tree is frozen now and then: a stall of the host.

This machine's host takes all its CPUs away for milliseconds at a time, now and then for over
20 ms (CI failed on stalls of 20.5 and 24.4 ms). Every process stops at once: the gateway, its
log writer, the virtual rig's broker and the test around them. This tool imitates that on
demand, so that a real-time test can be shown to survive it before CI meets it: at random
intervals it sends SIGSTOP to every process of the command's tree, waits, and sends SIGCONT.
The clocks run on meanwhile, as in a real stall.

Usage: ``python tools/freeze_tree.py [--stall 15 35] [--every 0.5 2] [--seed N] -- COMMAND...``
(stall lengths in ms, intervals in s, both drawn uniformly). Example: the real-time tests
under a stall of 15-35 ms every 0.5-2 s::

    python tools/freeze_tree.py -- .venv/bin/python -m pytest -q tests/test_command_gaps.py

It exits with the command's exit code and prints on stderr how many stalls it made.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import random
import signal
import subprocess
import sys
import time


def process_tree(root: int) -> list[int]:
    """``root`` and every process below it, parents first (``/proc/PID/task/*/children``)."""
    found, todo = [], [root]
    while todo:
        pid = todo.pop(0)
        found.append(pid)
        try:
            for task in os.listdir(f"/proc/{pid}/task"):
                with open(f"/proc/{pid}/task/{task}/children", encoding="ascii") as f:
                    todo.extend(int(child) for child in f.read().split())
        except OSError:  # it ended meanwhile
            continue
    return found


def _signal_all(pids: list[int], sig: signal.Signals) -> None:
    for pid in pids:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, sig)


def freeze(pids: list[int], seconds: float) -> None:
    """Stop every process of ``pids``, wait ``seconds``, let them go on."""
    _signal_all(pids, signal.SIGSTOP)
    try:
        time.sleep(seconds)
    finally:
        _signal_all(pids, signal.SIGCONT)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--stall", nargs=2, type=float, default=(15.0, 35.0),
                        metavar=("MIN_MS", "MAX_MS"), help="stall length range (ms)")
    parser.add_argument("--every", nargs=2, type=float, default=(0.5, 2.0),
                        metavar=("MIN_S", "MAX_S"), help="interval range between stalls (s)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("command", nargs=argparse.REMAINDER, help="-- COMMAND [ARGS...]")
    args = parser.parse_args(argv)
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        parser.error("no command given (after --)")
    rng = random.Random(args.seed)
    child = subprocess.Popen(command)
    stalls = 0
    try:
        while True:
            try:
                child.wait(timeout=rng.uniform(*args.every))
                break
            except subprocess.TimeoutExpired:
                freeze(process_tree(child.pid), rng.uniform(*args.stall) / 1e3)
                stalls += 1
    except KeyboardInterrupt:
        _signal_all(process_tree(child.pid), signal.SIGCONT)
        child.send_signal(signal.SIGINT)
        child.wait()
    print(f"freeze_tree: {stalls} stall(s) of {args.stall[0]:g}-{args.stall[1]:g} ms",
          file=sys.stderr)
    return child.returncode


if __name__ == "__main__":
    sys.exit(main())
