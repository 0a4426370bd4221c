"""Benchmark: SYNC -> reply round trip through the cross-process broker, beside a plain relay.

A pinger (this process) sends a SYNC (id 0x80, no data) once per millisecond, as the gateway
does, and waits for the reply (id 0x181, 8 bytes, a TPDO1) of an echo device that runs in its
own process; both use ``can.Bus(interface="virtual_bus", channel=PATH)``. The same pinger and
echo run against two servers, alive side by side and measured in alternating rounds:

- ``broker``: ``python -m virtual_bus serve`` (arbitration, frame time, end-of-frame stamps);
- ``relay``: the baseline, a plain Unix-socket relay in its own process that forwards each
  record of the broker's wire format (same size) to the other clients, with no bus model.

Prints the median and p99 round trip of each (µs), the ratios broker / relay, the floor the
bus model imposes on the broker (the SYNC's and the reply's frame times at 1 Mbit/s), and the
CPU time each server ran per round trip (Linux ``/proc``; on a 2-core machine shared by the
gateway, the drives and the broker, CPU is what delays a wake-up).

Usage: ``python tools/bench_broker.py [--samples N] [--rounds R]``
(``--role echo|relay --socket PATH`` are the child processes' modes).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import selectors
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import can

from virtual_bus.broker import RECORD_SIZE
from virtual_bus.bus_load import NS_PER_S
from virtual_bus.frame_timing import exact_frame_bits

SYNC_ID = 0x80
REPLY_ID = 0x181
REPLY_DATA = bytes([0x37, 0x12, 0x10, 0x27, 0x00, 0x00, 0xE8, 0x03])
PERIOD_S = 0.001
BITRATE = 1_000_000
_START_TIMEOUT_S = 10.0


def run_echo(path: str) -> int:
    """Echo device: answer every SYNC with one reply frame, until the server hangs up."""
    reply = can.Message(arbitration_id=REPLY_ID, is_extended_id=False, data=REPLY_DATA)
    with can.Bus(interface="virtual_bus", channel=path) as bus:
        while True:
            try:
                msg = bus.recv(None)
            except can.CanError:
                return 0
            if msg is not None and msg.arbitration_id == SYNC_ID:
                bus.send(reply)


def run_relay(path: str) -> int:
    """Baseline server: forward every whole record to every other client, nothing else."""
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(path)
    listener.listen(8)
    sel = selectors.DefaultSelector()
    sel.register(listener, selectors.EVENT_READ)
    buffers: dict[socket.socket, bytearray] = {}
    while True:
        for key, _ in sel.select():
            if key.fileobj is listener:
                conn, _ = listener.accept()
                buffers[conn] = bytearray()
                sel.register(conn, selectors.EVENT_READ)
                continue
            conn = key.fileobj  # type: ignore[assignment]
            data = conn.recv(65536)
            if not data:
                sel.unregister(conn)
                del buffers[conn]
                conn.close()
                if not buffers:
                    return 0
                continue
            buf = buffers[conn]
            buf += data
            whole = len(buf) - len(buf) % RECORD_SIZE
            if whole:
                out = bytes(buf[:whole])
                del buf[:whole]
                for other in buffers:
                    if other is not conn:
                        other.sendall(out)


def _spawn(*args: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, *args], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)


def _wait_for_socket(path: str, proc: subprocess.Popen[bytes]) -> None:
    deadline = time.monotonic() + _START_TIMEOUT_S
    while not os.path.exists(path):
        if proc.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"server for {path} did not start")
        time.sleep(0.01)


class Setup:
    """One server with its echo device, and the pinger's bus on it."""

    def __init__(self, name: str, server_args: list[str], path: str) -> None:
        self.name = name
        self.procs = [_spawn(*server_args)]
        _wait_for_socket(path, self.procs[0])
        self.bus = can.Bus(interface="virtual_bus", channel=path)
        self.procs.append(_spawn(__file__, "--role", "echo", "--socket", path))
        self.sync = can.Message(arbitration_id=SYNC_ID, is_extended_id=False, data=b"")
        deadline = time.monotonic() + _START_TIMEOUT_S
        while self.round_trip_us(0.1) is None:  # the echo device is up once it answers
            if time.monotonic() > deadline:
                raise RuntimeError(f"{name}: the echo device does not answer")

    def round_trip_us(self, timeout: float) -> float | None:
        """One SYNC -> reply, µs; ``None`` if no reply within ``timeout`` s."""
        t0 = time.perf_counter_ns()
        self.bus.send(self.sync)
        deadline = time.monotonic() + timeout
        while True:
            msg = self.bus.recv(max(0.0, deadline - time.monotonic()))
            if msg is None:
                return None
            if msg.arbitration_id == REPLY_ID:
                return (time.perf_counter_ns() - t0) / 1e3

    def server_cpu_s(self) -> float:
        """CPU time the server process (all its threads) has run so far, s (the scheduler's
        own account in ``/proc/PID/task/*/schedstat``, not sampled at clock ticks)."""
        total = 0
        for task in Path(f"/proc/{self.procs[0].pid}/task").iterdir():
            with contextlib.suppress(FileNotFoundError):
                total += int((task / "schedstat").read_text().split()[0])
        return total / 1e9

    def measure(self, samples: int) -> tuple[list[float], int]:
        """``samples`` round trips at the 1 kHz cadence: µs each, and how many got no reply."""
        rtts: list[float] = []
        lost = 0
        next_t = time.perf_counter() + PERIOD_S
        for _ in range(samples):
            delay = next_t - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            next_t += PERIOD_S
            rtt = self.round_trip_us(0.05)
            if rtt is None:
                lost += 1
            else:
                rtts.append(rtt)
        return rtts, lost

    def close(self) -> None:
        self.bus.shutdown()
        for proc in reversed(self.procs):
            if proc.poll() is None:
                proc.terminate()
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def _p99(values: list[float]) -> float:
    return statistics.quantiles(values, n=100)[98]


def _floor_us() -> float:
    bits = (exact_frame_bits(SYNC_ID, False, False, 0, b"")
            + exact_frame_bits(REPLY_ID, False, False, len(REPLY_DATA), REPLY_DATA))
    return bits * NS_PER_S / BITRATE / 1e3


@contextlib.contextmanager
def _setups(folder: str) -> Iterator[tuple[Setup, Setup]]:
    relay_path = str(Path(folder) / "relay.sock")
    broker_path = str(Path(folder) / "broker.sock")
    opened: list[Setup] = []
    try:
        opened.append(Setup("relay", [__file__, "--role", "relay", "--socket", relay_path],
                            relay_path))
        opened.append(Setup("broker", ["-m", "virtual_bus", "serve", "--socket", broker_path],
                            broker_path))
        yield opened[0], opened[1]
    finally:
        for setup in opened:
            setup.close()


def main() -> int:
    """Run the benchmark (or a child role) and print the figures; returns the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=2000, help="round trips per round")
    parser.add_argument("--rounds", type=int, default=3, help="alternating rounds")
    parser.add_argument("--role", choices=("echo", "relay"), help=argparse.SUPPRESS)
    parser.add_argument("--socket", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.role == "echo":
        return run_echo(args.socket)
    if args.role == "relay":
        return run_relay(args.socket)
    results: dict[str, list[float]] = {"relay": [], "broker": []}
    lost = {"relay": 0, "broker": 0}
    cpu = {"relay": 0.0, "broker": 0.0}
    with tempfile.TemporaryDirectory(prefix="bench-broker-") as folder, \
            _setups(folder) as (relay, broker):
        for setup in (relay, broker):
            setup.measure(200)  # warm-up
        for _ in range(args.rounds):
            for setup in (relay, broker):
                cpu_before = setup.server_cpu_s()
                rtts, missing = setup.measure(args.samples)
                cpu[setup.name] += setup.server_cpu_s() - cpu_before
                results[setup.name] += rtts
                lost[setup.name] += missing
    print(f"SYNC -> reply round trip, {args.rounds} x {args.samples} at 1 kHz, echo in its own "
          f"process")
    for name in ("relay", "broker"):
        values = results[name]
        per_trip = cpu[name] / (args.rounds * args.samples) * 1e6
        print(f"  {name:<7} median {statistics.median(values):7.1f} us  p99 {_p99(values):7.1f} us"
              f"  no reply {lost[name]}  server CPU {per_trip:5.1f} us per round trip")
    floor = _floor_us()
    med_b, med_r = statistics.median(results["broker"]), statistics.median(results["relay"])
    print(f"  bus model floor (SYNC + reply frame time at 1 Mbit/s): {floor:.1f} us")
    print(f"  ratio broker / relay: median {med_b / med_r:.2f}  "
          f"p99 {_p99(results['broker']) / _p99(results['relay']):.2f}  "
          f"(median minus floor: {(med_b - floor) / med_r:.2f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
