"""The simulated drives against the ``canopen`` library as master, across processes (issue 3).

``python -m virtual_bus serve`` and ``python -m virtual_bus drives`` run as subprocesses on a
Unix socket in a temporary directory; the test process is the CANopen master on the same
broker, on the wall clock. Every wait has a deadline; nothing asserts on timing.
"""

from __future__ import annotations

import os
import queue
import signal
import struct
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import canopen
import pytest

from virtual_bus.spec import DEFAULT_EDS

CONFIG = Path(__file__).parent / "data" / "rig-min.yaml"
NODE = 1
DEADLINE = 10.0  # s, wall clock, for anything the test waits for


def _wait_for(path: Path, process: subprocess.Popen[bytes]) -> None:
    end = time.monotonic() + DEADLINE
    while not path.exists():
        if process.poll() is not None or time.monotonic() > end:
            pytest.fail(f"broker did not come up: {process.communicate()[1].decode()}")
        time.sleep(0.02)


def _stop(process: subprocess.Popen[bytes]) -> int:
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
    try:
        return process.wait(DEADLINE)
    except subprocess.TimeoutExpired:
        process.kill()
        return process.wait()


class Master:
    """A canopen network on the broker, node 1 as a RemoteNode from the shipped EDS."""

    def __init__(self, socket_path: Path) -> None:
        self.network = canopen.Network()
        self.network.NOTIFIER_CYCLE = 0.05  # recv timeout of its thread: a quick disconnect
        self.network.connect(interface="virtual_bus", channel=str(socket_path))
        self.node = self.network.add_node(NODE, str(DEFAULT_EDS))
        self.node.sdo.RESPONSE_TIMEOUT = 2.0
        self.boot: queue.Queue[bytes] = queue.Queue()
        self.emcy: queue.Queue[int] = queue.Queue()
        self.network.subscribe(0x700 + NODE, lambda _id, data, _ts: self.boot.put(bytes(data)))
        self.network.subscribe(
            0x80 + NODE, lambda _id, data, _ts: self.emcy.put(struct.unpack_from("<H", data)[0])
        )

    def next_emcy(self) -> int:
        return self.emcy.get(timeout=DEADLINE)


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Master, bytes]]:
    directory = tmp_path_factory.mktemp("interop")
    socket_path = directory / "bus.sock"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    serve = subprocess.Popen(
        [sys.executable, "-m", "virtual_bus", "serve", "--socket", str(socket_path)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env=env,
    )
    master: Master | None = None
    drives: subprocess.Popen[bytes] | None = None
    try:
        _wait_for(socket_path, serve)
        master = Master(socket_path)
        drives = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "virtual_bus",
                "drives",
                "--config",
                str(CONFIG),
                "--socket",
                str(socket_path),
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env=env,
        )
        boot = master.boot.get(timeout=DEADLINE)
        yield master, boot
    finally:
        if master is not None:
            master.network.disconnect()
        if drives is not None:
            assert _stop(drives) == 0
        _stop(serve)


def test_boot_up_seen(rig: tuple[Master, bytes]) -> None:
    _, boot = rig
    assert boot == b"\x00"


def test_device_type(rig: tuple[Master, bytes]) -> None:
    master, _ = rig
    assert master.node.sdo[0x1000].raw == 0x00020192


def test_mode_of_operation_is_mirrored(rig: tuple[Master, bytes]) -> None:
    master, _ = rig
    master.node.sdo[0x6060].raw = 10
    assert master.node.sdo[0x6061].raw == 10


Layout = list[tuple[int, bool, int, list[tuple[int, int, int]]]]


def _eds_tpdo_layout() -> Layout:
    od = canopen.import_od(str(DEFAULT_EDS), NODE)
    layout = []
    for n in range(4):
        cob = od[0x1800 + n][1].default
        entries = [od[0x1A00 + n][sub].default for sub in range(1, od[0x1A00 + n][0].default + 1)]
        mapped = [(e >> 16, (e >> 8) & 0xFF, e & 0xFF) for e in entries]
        layout.append((cob & 0x7FF, not cob & (1 << 31), od[0x1800 + n][2].default, mapped))
    return layout


def test_tpdo_mapping_read_back_equals_the_eds(rig: tuple[Master, bytes]) -> None:
    master, _ = rig
    master.node.tpdo.read()
    read_back = [
        (
            pdo.cob_id & 0x7FF,
            pdo.enabled,
            pdo.trans_type,
            [(v.index, v.subindex, v.length) for v in pdo.map],
        )
        for pdo in master.node.tpdo.map.values()
    ]
    assert read_back == _eds_tpdo_layout()
    assert read_back[0] == (0x181, True, 1, [(0x6041, 0, 16), (0x6064, 0, 32), (0x6077, 0, 16)])


def test_enable_then_fault_and_reset_on_rising_edge(rig: tuple[Master, bytes]) -> None:
    master, _ = rig
    sdo = master.node.sdo
    sdo[0x6060].raw = 10
    states = []
    for controlword in (0x06, 0x07, 0x0F):
        sdo[0x6040].raw = controlword
        states.append(sdo[0x6041].raw & 0x6F)
    assert states == [0x21, 0x23, 0x27]  # ready to switch on, switched on, operation enabled
    master.network.sync.transmit()  # arms the SYNC watchdog (rig-min.yaml: 50 ms)
    assert master.next_emcy() == 0x8130
    assert sdo[0x6041].raw & 0x4F == 0x08  # fault
    assert sdo[0x603F].raw == 0x8130
    sdo[0x6040].raw = 0x00
    assert sdo[0x6041].raw & 0x4F == 0x08  # bit 7 low: still in fault
    sdo[0x6040].raw = 0x80  # rising edge of bit 7
    assert master.next_emcy() == 0x0000
    assert sdo[0x6041].raw & 0x4F == 0x40  # switch on disabled
