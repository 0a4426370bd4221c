"""kill -9 of the gateway in real time: the simulated drives stop by themselves.

The test owns the broker and its drives (``python -m virtual_bus serve --drives``), so they
outlive the gateway; the gateway is the real ``psmc-hil run --virtual --realtime`` in a child
process whose rig is that broker (the one seam: ``_realtime_virtual_rig``). The drives' own SYNC
and RPDO watchdogs are off: only the heartbeat consumer armed at bring-up (0x1016, 300 ms on
the host's 0x77F) and 0x6007 = 3 (quick stop) can stop them. The times are the broker's frame
times (the drive side), not this process's.
"""

from __future__ import annotations

import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import can
import canopen
import pytest
from realtime_helpers import LAX_YAML
from test_gateway import write_config

from psmc_hil.config import load_config
from psmc_hil.gateway import build_trajectory

CONSUMER_S = 0.3
GATEWAY = """
import sys, time
import can
import psmc_hil.gateway as g

def broker_rig(config, start):
    bus = can.Bus(interface="virtual_bus", channel=sys.argv[1])
    clock = g._realtime_clock(config)
    return g._Rig(bus, clock, time.time_ns() - clock.now_ns(), close=bus.shutdown)

g._realtime_virtual_rig = broker_rig
from psmc_hil.cli import main
sys.exit(main(["run", "--config", sys.argv[2], "--virtual", "--realtime",
               "--duration", "60", "--out", sys.argv[3]]))
"""
BODY = (  # a slow loop and lax watchdogs: this test is about the drives, not timing
    "loop: {period: 0.004, feedback_deadline: 0.003}\n"
    f"{LAX_YAML}"  # the drives' own SYNC and RPDO watchdogs among them
)


def _wait(predicate: object, seconds: float) -> None:
    deadline = time.monotonic() + seconds
    while not predicate():  # type: ignore[operator]
        if time.monotonic() > deadline:
            raise AssertionError("timed out")
        time.sleep(0.01)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Unix sockets, kill -9")
def test_drives_stop_by_themselves_within_the_consumer_time(tmp_path: Path) -> None:
    config_path = write_config(tmp_path, BODY)
    config = load_config(config_path, virtual=True)
    start = build_trajectory(config).position(config.scenario.t0)
    resolved = tmp_path / "resolved.yaml"
    resolved.write_text(config.resolved_yaml(), encoding="utf-8")
    sock = str(tmp_path / "bus.sock")
    broker = subprocess.Popen(
        [sys.executable, "-m", "virtual_bus", "serve", "--socket", sock, "--drives",
         str(resolved), "--start", repr(start[0]), repr(start[1])],
        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )
    gateway = None
    try:
        _wait(lambda: os.path.exists(sock), 20)
        time.sleep(0.2)
        observer = can.Bus(interface="virtual_bus", channel=sock)
        try:
            gateway = subprocess.Popen(
                [sys.executable, "-c", GATEWAY, sock, str(config_path), str(tmp_path / "r.mcap")],
                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
            )
            tpdos = 0
            last_beat = 0.0
            deadline = time.monotonic() + 60
            while tpdos < 500:  # the loop runs: both drives send TPDO1 every period
                assert gateway.poll() is None, gateway.stderr.read().decode()  # type: ignore[union-attr]
                assert time.monotonic() < deadline, "the gateway's loop did not start"
                msg = observer.recv(1.0)
                if msg is not None and msg.arbitration_id in (0x181, 0x182):
                    tpdos += 1
                elif msg is not None and msg.arbitration_id == 0x77F:
                    last_beat = msg.timestamp
            os.kill(gateway.pid, signal.SIGKILL)
            gateway.wait(10)
            emcy: dict[int, tuple[float, int]] = {}
            until = time.monotonic() + 5.0
            while len(emcy) < 2 and time.monotonic() < until:
                msg = observer.recv(0.5)
                if msg is None:
                    continue
                if msg.arbitration_id == 0x77F:
                    last_beat = msg.timestamp
                elif msg.arbitration_id in (0x81, 0x82) and msg.arbitration_id not in emcy:
                    code = struct.unpack_from("<H", msg.data)[0]
                    emcy[msg.arbitration_id] = (msg.timestamp, code)
            assert sorted(emcy) == [0x81, 0x82], emcy
            assert last_beat > 0.0
            for stamp, code in emcy.values():
                assert code == 0x8130
                # the broker's timer may run a little late on a loaded machine: 50 ms slack
                assert CONSUMER_S - 0.002 <= stamp - last_beat <= CONSUMER_S + 0.05
            network = canopen.Network(observer)
            network.notifier = can.Notifier(observer, network.listeners, timeout=0.1)
            try:
                for node_id in (1, 2):
                    node = network.add_node(node_id)
                    statusword = struct.unpack("<H", node.sdo.upload(0x6041, 0))[0]
                    assert statusword & 0x6F == 0x40 or statusword & 0x4F == 0x40, hex(statusword)
            finally:
                network.notifier.stop()
        finally:
            observer.shutdown()
    finally:
        if gateway is not None and gateway.poll() is None:
            gateway.kill()
            gateway.wait()
        broker.terminate()
        try:
            broker.wait(10)
        except subprocess.TimeoutExpired:
            broker.kill()
            broker.wait()
        if broker.stderr is not None:
            broker.stderr.close()
        if gateway is not None and gateway.stderr is not None:
            gateway.stderr.close()
