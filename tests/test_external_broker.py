"""``bus: {interface: virtual_bus, channel: <broker socket>}`` is a bus like any other, and
``--virtual --realtime`` names its broker's socket so python-can tools can attach.

The gateway runs in its own process, as a user starts it; the broker (``python -m virtual_bus
serve --drives``) in another. Every wait has a deadline; nothing asserts on timing.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
from realtime_helpers import LAX_YAML

from psmc_hil.config import load_config
from psmc_hil.gateway import build_trajectory
from psmc_hil.replay.reader import read_log

ROOT = Path(__file__).resolve().parent.parent
VIRTUAL = ROOT / "configs" / "virtual.yaml"
CLI = [sys.executable, "-c", "import sys; from psmc_hil.cli import main; sys.exit(main())"]
#: The tests are about the bus, not timing (realtime_helpers).
RELAXED = f"{LAX_YAML}drives: {{heartbeat_timeout: 30.0}}\n"


@pytest.fixture
def serve(tmp_path: Path) -> Iterator[Path]:
    """``python -m virtual_bus serve --drives`` configs/virtual.yaml's drives (with
    ``RELAXED``'s) on a socket in tmp_path."""
    sock = tmp_path / "drives.sock"
    relaxed = tmp_path / "relaxed.yaml"
    relaxed.write_text(f"base: {VIRTUAL}\n{RELAXED}", encoding="utf-8")
    config = load_config(relaxed)
    drives = tmp_path / "drives.yaml"  # resolved: serve reads no base:
    drives.write_text(config.resolved_yaml(), encoding="utf-8")
    start = build_trajectory(config).position(config.scenario.t0)
    proc = subprocess.Popen(
        [sys.executable, "-m", "virtual_bus", "serve", "--socket", str(sock),
         "--drives", str(drives), "--start", repr(float(start[0])), repr(float(start[1]))],
        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )
    try:
        deadline = time.monotonic() + 30
        while not sock.exists():
            assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
            assert time.monotonic() < deadline, "the broker did not come up"
            time.sleep(0.05)
        yield sock
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        if proc.stderr:
            proc.stderr.close()


@pytest.mark.parametrize("channel", ["/tmp/some/bus.sock", "bus.sock"])
def test_a_broker_channel_is_not_the_virtual_rig(tmp_path: Path, channel: str) -> None:
    """``virtual_bus`` on a socket: no rig of ours (a bus like can0); ``--virtual`` puts the
    same configuration on the virtual rig, on the in-process channel ``rig0``."""
    config = tmp_path / "x.yaml"
    config.write_text(f"base: {VIRTUAL}\nbus: {{interface: virtual_bus, channel: {channel}}}\n"
                      "scenario: {events: []}\n", encoding="utf-8")
    plain = load_config(config)
    assert not plain.is_virtual and plain.bus.channel == channel
    virtual = load_config(config, virtual=True)
    assert virtual.is_virtual and virtual.bus.channel == "rig0" and virtual.rig is not None


def test_a_plain_config_runs_against_an_external_broker(serve: Path, tmp_path: Path) -> None:
    """No ``--virtual``: the gateway opens the broker's socket as its bus and drives the
    simulated drives hosted there in real time (issue 12)."""
    config = tmp_path / "external.yaml"
    # The robot of the default rig; its rig: section is not used (the broker runs the drives)
    # and its hardware events cannot be (they need the project's own rig: refused).
    config.write_text(
        f"base: {VIRTUAL}\nbus: {{interface: virtual_bus, channel: {serve}}}\n"
        f"scenario: {{events: []}}\n{RELAXED}",
        encoding="utf-8",
    )
    out = tmp_path / "external.mcap"
    done = subprocess.run(
        [*CLI, "run", "--config", str(config), "--duration", "1.0", "--out", str(out)],
        capture_output=True, text=True, timeout=120, env={**os.environ, "TMPDIR": str(tmp_path)},
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "Traceback" not in done.stderr
    log = read_log(out)
    assert log.metadata["psmc_hil.run"]["channel"] == str(serve)
    tpdo1 = {int(i) for i in log.frames_rx["id"] if 0x181 <= i <= 0x1FF}
    assert tpdo1 == {0x181, 0x182}, "the drives' TPDO1 are not in the log"
    # 1000 cycles planned; a loaded machine skips some (71-93 of a 0.3 s run were seen)
    assert len(log.states["cycle"]) > 100


def test_virtual_realtime_prints_the_broker_socket(tmp_path: Path) -> None:
    """``--virtual --realtime`` prints the broker's socket path before the loop starts, and
    a python-can bus opened on it sees the run's frames (as ``can.logger`` would)."""
    config = tmp_path / "rt.yaml"
    config.write_text(f"base: {VIRTUAL}\n{RELAXED}", encoding="utf-8")
    proc = subprocess.Popen(
        [*CLI, "run", "--config", str(config), "--virtual", "--realtime", "--duration", "600",
         "--out", str(tmp_path / "rt.mcap")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "TMPDIR": str(tmp_path)},
    )
    try:
        assert proc.stdout is not None
        lines = [proc.stdout.readline() for _ in range(2)]
        named = [line for line in lines if "virtual bus broker:" in line]
        assert len(named) == 1, "".join(lines) + (proc.stderr.read() if proc.stderr else "")
        sock = named[0].split("virtual bus broker:", 1)[1].split()[0]
        assert os.path.exists(sock), named[0]
        with can.Bus(interface="virtual_bus", channel=sock) as sniffer:
            seen: set[int] = set()
            deadline = time.monotonic() + 60
            while not {0x080, 0x181, 0x182} <= seen and time.monotonic() < deadline:
                msg = sniffer.recv(1.0)
                if msg is not None:
                    seen.add(msg.arbitration_id)
            assert {0x080, 0x181, 0x182} <= seen, f"saw only {sorted(seen)}"
    finally:
        proc.terminate()
        try:
            proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
