"""Drive-side protection: the host heartbeat, 0x1016 and 0x6007 armed at bring-up, and the
simulated drive's heartbeat consumer acting on them (CiA 301 / CiA 402)."""

from __future__ import annotations

import struct
import time
from pathlib import Path

import can
import pytest
from test_driver_bringup import SimRig, make_rig
from test_gateway import run
from test_sim_drive import EMCY, Bench, emcy_codes

from cia402.objects import State
from drivers.cia402.host_heartbeat import HostHeartbeat
from drivers.errors import BringUpError
from drivers.events import Level
from psmc_hil.replay.reader import read_log
from virtual_bus.spec import DriveSpec

MS = 1_000_000
HOST = 127
HOST_HEARTBEAT = 0x700 + HOST


def quiet_spec() -> DriveSpec:
    """A drive whose own SYNC and RPDO watchdogs are off: only the consumer can stop it."""
    return DriveSpec(
        node_id=1,
        joint=0,
        counts_per_rev=4096,
        gear_ratio=50.0,
        rated_torque=0.5,
        max_torque=1000,
        sync_timeout=0.0,
        command_timeout=0.0,
    )


def armed_bench(option: int) -> Bench:
    bench = Bench(quiet_spec())
    assert bench.sdo_write(0x1016, 1, HOST << 16 | 300, 4).data[0] == 0x60
    assert bench.sdo_write(0x6007, 0, option, 2).data[0] == 0x60
    bench.enable()
    return bench


@pytest.mark.parametrize(
    ("option", "after"),
    [(1, State.FAULT), (2, State.SWITCH_ON_DISABLED), (3, State.SWITCH_ON_DISABLED)],
)
def test_host_silent_for_the_consumer_time_stops_the_drive(option: int, after: State) -> None:
    bench = armed_bench(option)
    for _ in range(5):  # the host beats every 100 ms: the drive stays enabled
        bench.send(HOST_HEARTBEAT, b"\x05")
        frames = bench.run(100.0)
        assert not emcy_codes(frames)
    assert bench.drive.state is State.OPERATION_ENABLED
    last_beat = bench.medium.now_ns() - 100 * MS
    frames = bench.run(199.0)  # 299 ms after the last beat: still enabled
    assert bench.drive.state is State.OPERATION_ENABLED and not emcy_codes(frames)
    frames = bench.run(2.0)
    assert emcy_codes(frames) == [0x8130]
    emcy = next(f for f in frames if f.arbitration_id == EMCY)
    assert round(emcy.timestamp * 1e9) - last_beat <= 301 * MS
    assert bench.drive.state is after


def test_consumer_watches_only_after_the_first_heartbeat_and_off_by_default() -> None:
    bench = armed_bench(3)
    bench.run(1000.0)  # configured, but no host heartbeat seen yet: nothing to miss
    assert bench.drive.state is State.OPERATION_ENABLED
    plain = Bench(quiet_spec())  # 0x1016 left at its default 0: off
    plain.enable()
    plain.send(HOST_HEARTBEAT, b"\x05")
    assert not emcy_codes(plain.run(1000.0))
    assert plain.drive.state is State.OPERATION_ENABLED


def test_reset_communication_clears_the_consumer() -> None:
    bench = armed_bench(3)
    bench.send(0x000, bytes((0x82, 1)))  # NMT reset communication: 0x1016 back to 0
    bench.run()
    assert struct.unpack("<I", bench.sdo_read(0x1016, 1))[0] == 0


def test_bring_up_arms_every_drive_and_says_so() -> None:
    rig: SimRig = make_rig()
    try:
        rig.group.bring_up()
        for drive in rig.drives:
            assert drive.consumer_node == HOST
        assert rig.group.protection_line() == (
            "node 1: heartbeat consumer 300 ms on host node 127, 0x6007 = 3 (quick stop); "
            "node 2: heartbeat consumer 300 ms on host node 127, 0x6007 = 3 (quick stop)"
        )
        assert rig.group.host_heartbeat.running
        rig.group.shutdown()
        assert not rig.group.host_heartbeat.running
    finally:
        rig.close()


def test_a_drive_refusing_0x6007_is_refused_unless_allowed() -> None:
    # The simulated drive's EDS limits 0x6007 to 0..3: -1 (manufacturer-specific) is refused.
    rig: SimRig = make_rig(abort_connection_option=-1)
    try:
        with pytest.raises(BringUpError, match=r"node 1: drive-side protection: 0x6007 .*refused"):
            rig.group.bring_up()
        assert all(d.state is not State.OPERATION_ENABLED for d in rig.drives)
    finally:
        rig.close()
    rig = make_rig(abort_connection_option=-1, allow_unprotected=True)
    try:
        rig.group.bring_up()
        warnings = rig.events.texts(Level.WARN)
        assert any(t.startswith("unprotected (0x6007 abort connection option code refused")
                   for t in warnings), warnings
        assert "node 2: heartbeat consumer 300 ms on host node 127, 0x6007 not set" in (
            rig.group.protection_line()
        )
    finally:
        rig.group.shutdown()
        rig.close()


def test_virtual_run_logs_the_protection_writes_and_the_host_heartbeat(tmp_path: Path) -> None:
    code, out = run(tmp_path, "", duration=0.5)
    assert code == 0
    log = read_log(out)
    tx = log.frames_tx
    writes = {
        (int(f["id"]), bytes(f["data"][:4]))
        for f in tx
        if 0x601 <= f["id"] <= 0x602 and f["data"][0] & 0xE0 == 0x20
    }
    for node in (1, 2):
        assert (0x600 + node, b"\x23\x16\x10\x01") in writes  # 0x1016:01, 4 bytes
        assert (0x600 + node, b"\x2b\x07\x60\x00") in writes  # 0x6007, 2 bytes
    texts = [t for _, _, _, t in log.events]
    assert any("host heartbeat 0x77F every 100 ms" in t for t in texts)


def test_the_host_node_id_must_be_its_own() -> None:
    from drivers.errors import DriveConfigError

    with pytest.raises(DriveConfigError, match="host node id 2 is also a drive's node id"):
        make_rig(host_node_id=2)


def test_config_refuses_a_host_node_id_of_a_joint(tmp_path: Path) -> None:
    from test_gateway import write_config

    from psmc_hil.config import load_config
    from psmc_hil.errors import HilError

    path = write_config(tmp_path, "drives: {host_node_id: 1}\n")
    with pytest.raises(HilError, match=r"drives\.host_node_id.*also a joint's node_id"):
        load_config(path, virtual=True)


class RefusingBus(can.BusABC):
    """A bus that refuses its first sends (as in a bus-off), then takes them; no native
    periodic sending, so python-can's thread runs the task."""

    def __init__(self, refusals: int) -> None:
        super().__init__(channel="refusing")
        self.refusals = refusals
        self.sent: list[int] = []

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.refusals:
            self.refusals -= 1
            raise can.CanOperationError("bus-off")
        self.sent.append(msg.arbitration_id)

    def _recv_internal(self, timeout: float | None) -> tuple[None, bool]:
        return None, False


def test_the_host_heartbeat_outlives_a_bus_off() -> None:
    """python-can's periodic thread stops at the first failed send: a short bus-off would have
    silenced the host for good and stopped healthy drives by their consumer."""
    bus = RefusingBus(refusals=3)
    beat = HostHeartbeat(bus, HOST, 0.005)
    beat.start()
    try:
        deadline = time.monotonic() + 5.0
        while len(bus.sent) < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        beat.stop()
        bus.shutdown()
    assert bus.refusals == 0
    assert bus.sent[:3] == [HOST_HEARTBEAT] * 3
