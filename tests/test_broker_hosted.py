"""Simulated drives hosted in the broker (``serve --drives``), the plant ticker, CPU split."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
from bus_helpers import std

from psmc_hil.virtual_rig import split_cpus
from virtual_bus.__main__ import main as cli_main
from virtual_bus.broker import Broker
from virtual_bus.errors import SpecError, VirtualBusInitializationError
from virtual_bus.frame_timing import exact_frame_bits
from virtual_bus.medium import Medium
from virtual_bus.rig import Rig
from virtual_bus.rig_cli import (
    PLANT_LEAD_NS,
    POLL_AFTER_NS,
    POLL_BEFORE_NS,
    PlantTicker,
    host_on_medium,
    load_rig_file,
)

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "virtual.yaml"
PERIOD = 1_000_000


def recv_id(bus: can.BusABC, wanted: set[int], timeout: float = 5.0) -> dict[int, can.Message]:
    """The first frame of each wanted id (others are skipped)."""
    got: dict[int, can.Message] = {}
    deadline = time.monotonic() + timeout
    while set(got) != wanted and time.monotonic() < deadline:
        msg = bus.recv(0.1)
        if msg is not None and msg.arbitration_id in wanted:
            got.setdefault(msg.arbitration_id, msg)
    return got


@pytest.fixture
def hosted(tmp_path: Path) -> Iterator[tuple[str, Rig, list[tuple[int, int]]]]:
    """A broker hosting the default rig; yields its socket, the rig and its poll windows."""
    rig_file = load_rig_file(str(CONFIG))
    medium = Medium(clock="wall", name="hosted")
    path = str(tmp_path / "bus.sock")
    broker = Broker(path, medium, spin_ns=20_000)
    windows: list[tuple[int, int]] = []

    def expect(start: int, end: int) -> None:
        windows.append((start, end))
        broker.poll_window(start, end)

    rig = host_on_medium(medium, rig_file.spec, first_sync_at=rig_file.t0,
                         sync_period=rig_file.period, expect=expect)
    broker.start()
    try:
        yield path, rig, windows
    finally:
        broker.close()
        rig.close()
        medium.close()


def test_hosted_drives_answer_nmt_sdo_and_sync_with_truthful_frame_times(
    hosted: tuple[str, Rig, list[tuple[int, int]]],
) -> None:
    path, rig, windows = hosted
    with can.Bus(interface="virtual_bus", channel=path) as bus:
        bus.send(std(0x000, b"\x82\x00"))  # reset communication, all nodes: a new boot-up
        boot = recv_id(bus, {0x701, 0x702})
        assert set(boot) == {0x701, 0x702}
        assert all(m.data == bytearray(b"\x00") for m in boot.values())
        # SDO upload of the device type 0x1000 from node 1: the drive's SDO server answers.
        bus.send(std(0x601, bytes([0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0])))
        reply = recv_id(bus, {0x581})[0x581]
        assert reply.data[0] & 0xE0 == 0x40 and reply.data[1:4] == bytearray(b"\x00\x10\x00")
        bus.send(std(0x000, b"\x01\x00"))  # NMT start: TPDO1 on every SYNC
        time.sleep(0.01)
        for _ in range(30):
            sent = time.time()
            bus.send(std(0x80))
            tpdo = recv_id(bus, {0x181, 0x182})
            assert set(tpdo) == {0x181, 0x182}
            first, second = sorted(tpdo.values(), key=lambda m: m.timestamp)
            assert first.arbitration_id == 0x181  # lower id wins arbitration
            sync_s = exact_frame_bits(0x80, False, False, 0, b"") / 1e6
            bits = [exact_frame_bits(m.arbitration_id, False, False, 8, bytes(m.data))
                    for m in (first, second)]
            # The SYNC went on the bus after it was sent, each TPDO after the SYNC's end, the
            # second after the first: end times at least the frame times apart (1 Mbit/s).
            assert first.timestamp >= sent + sync_s + bits[0] / 1e6 - 1e-6
            assert second.timestamp >= first.timestamp + bits[1] / 1e6 - 1e-6
            time.sleep(0.001)
    # SYNCs once per ms: the ticker asked for poll windows around the next expected SYNC.
    assert windows
    opened = [w for w in windows if w != (0, 0)]
    assert opened and all(end - start == POLL_BEFORE_NS + POLL_AFTER_NS for start, end in opened)
    # The plant was integrated on the rig's clock ahead of the SYNCs.
    assert rig.plant.time_ns > 0


def test_host_on_medium_needs_a_wall_clock_medium() -> None:
    medium = Medium(name="lockstep-host")
    try:
        with pytest.raises(VirtualBusInitializationError):
            host_on_medium(medium, load_rig_file(str(CONFIG)).spec)
    finally:
        medium.close()


class _FakeClock:
    def __init__(self) -> None:
        self.now = 0
        self.scheduled: list[int] = []

    def now_ns(self) -> int:
        return self.now

    def schedule(self, t_ns: int, callback: object) -> None:
        self.scheduled.append(t_ns)


class _FakePlant:
    def __init__(self) -> None:
        self.time_ns = 0

    def advance_to(self, t_ns: int) -> None:
        assert t_ns >= self.time_ns
        self.time_ns = t_ns


def test_plant_ticker_steps_ahead_of_the_next_sync_and_idles_without_syncs() -> None:
    clock, plant = _FakeClock(), _FakePlant()
    windows: list[tuple[int, int]] = []
    ticker = PlantTicker(
        plant, clock, PERIOD, 5_000, lambda a, b: windows.append((a, b)),  # type: ignore[arg-type]
    )
    # No SYNC yet: integrate every period, no window.
    clock.now = 3 * PERIOD
    ticker.tick()
    assert plant.time_ns == 3 * PERIOD and clock.scheduled[-1] == 4 * PERIOD and not windows
    # A SYNC ended at 3.1 ms: the next tick is PLANT_LEAD_NS before 4.1 ms.
    seen: list[can.Message] = []
    watch = ticker.watch(seen.append)
    clock.now = 3 * PERIOD + 100_000
    watch(std(0x80))
    assert seen and ticker.last_sync_ns == clock.now and windows[-1] == (0, 0)
    clock.now = 3 * PERIOD + 300_000
    ticker.tick()
    assert clock.scheduled[-1] == 4 * PERIOD + 100_000 - PLANT_LEAD_NS
    assert windows[-1] == (4 * PERIOD + 100_000 + 5_000 - POLL_BEFORE_NS,
                           4 * PERIOD + 100_000 + 5_000 + POLL_AFTER_NS)
    # At that tick, just before the SYNC: the one after is next.
    clock.now = clock.scheduled[-1]
    ticker.tick()
    assert plant.time_ns == clock.now
    assert clock.scheduled[-1] == 5 * PERIOD + 100_000 - PLANT_LEAD_NS
    # Other frames do not count as SYNC; three periods without one: back to idle steps.
    watch(std(0x181, bytes(8)))
    clock.now = 7 * PERIOD
    ticker.tick()
    assert ticker.next_sync(clock.now) is None and clock.scheduled[-1] == 8 * PERIOD


def test_split_cpus_keeps_the_gateway_cpu_and_needs_two() -> None:
    assert split_cpus({0, 1}, None) == (1, {0})
    assert split_cpus({0, 1, 2, 3}, 3) == (2, {0, 1, 3})
    assert split_cpus({0}, None) is None
    assert split_cpus({5}, 5) is None


def test_serve_drives_bad_file_is_one_line_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("scenario: {t0: soon}\n", encoding="utf-8")
    code = cli_main(["serve", "--socket", str(tmp_path / "s.sock"), "--drives", str(bad)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and str(bad) in err[0] and "scenario.t0" in err[0]


def test_load_rig_file_reads_seed_and_period(tmp_path: Path) -> None:
    rig_file = load_rig_file(str(CONFIG))
    assert rig_file.t0 == -1.0 and rig_file.seed == 0 and rig_file.period == 0.001
    bad = tmp_path / "p.yaml"
    bad.write_text(CONFIG.read_text(encoding="utf-8").replace("period: 0.001", "period: -1"),
                   encoding="utf-8")
    with pytest.raises(SpecError, match=r"loop\.period"):
        load_rig_file(str(bad))
