"""``python -m virtual_bus drives`` and ``serve`` as processes: they end when their peer is gone."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can

ROOT = Path(__file__).resolve().parent.parent


def spawn(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "virtual_bus", *args],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )


def test_drives_exit_when_the_broker_dies(tmp_path: Path) -> None:
    sock = tmp_path / "bus.sock"
    broker = spawn("serve", "--socket", str(sock))
    drives = None
    try:
        deadline = time.monotonic() + 20
        while not sock.exists():
            assert time.monotonic() < deadline and broker.poll() is None
            time.sleep(0.02)
        time.sleep(0.2)  # listening
        with can.Bus(interface="virtual_bus", channel=str(sock)) as watcher:
            drives = spawn("drives", "--config", str(ROOT / "configs" / "virtual.yaml"),
                           "--socket", str(sock))
            # Serving once both have booted (a fixed wait let a loaded machine kill the broker
            # while the drives were still attaching: exit 2, "cannot reach the broker").
            booted: set[int] = set()
            deadline = time.monotonic() + 30
            while booted != {0x701, 0x702} and time.monotonic() < deadline:
                msg = watcher.recv(0.5)
                if msg is not None and msg.arbitration_id in (0x701, 0x702):
                    booted.add(msg.arbitration_id)
        assert booted == {0x701, 0x702}, drives.stderr.read() if drives.stderr else ""
        assert drives.poll() is None, drives.stderr.read() if drives.stderr else ""
        os.kill(broker.pid, signal.SIGKILL)
        broker.wait(timeout=10)
        _, err = drives.communicate(timeout=20)
        assert drives.returncode == 1
        assert "lost the bus" in err
        assert "Traceback" not in err.split("lost the bus")[-1]
    finally:
        for proc in (drives, broker):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
