"""A serving process runs without the cyclic collector: set-up frozen, nothing left to collect."""

from __future__ import annotations

import gc
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
from bus_helpers import std
from test_broker_hosted import recv_id

from virtual_bus.broker import Broker
from virtual_bus.medium import Medium
from virtual_bus.rig_cli import host_on_medium, load_rig_file
from virtual_bus.serving import without_collector

ROOT = Path(__file__).resolve().parent.parent


def test_without_collector_freezes_and_restores() -> None:
    assert gc.isenabled()
    with without_collector():
        assert not gc.isenabled()
        assert gc.get_freeze_count() > 0
    assert gc.isenabled() and gc.get_freeze_count() == 0


@pytest.fixture
def hosted_rig(tmp_path: Path) -> Iterator[str]:
    rig_file = load_rig_file(str(ROOT / "configs" / "virtual.yaml"))
    medium = Medium(clock="wall", name="gc")
    path = str(tmp_path / "bus.sock")
    broker = Broker(path, medium, spin_ns=20_000)
    rig = host_on_medium(medium, rig_file.spec, first_sync_at=rig_file.t0,
                         sync_period=rig_file.period, expect=broker.poll_window)
    broker.start()
    try:
        yield path
    finally:
        broker.close()
        rig.close()
        medium.close()


def test_the_cyclic_path_of_a_hosted_rig_makes_no_reference_cycles(hosted_rig: str) -> None:
    """SYNC, TPDOs, RPDOs through the broker and the hosted drives, the plant ticker: with
    the collector off, nothing is left for it afterwards, so turning it off while serving
    loses no memory (reference counting frees it all)."""
    with can.Bus(interface="virtual_bus", channel=hosted_rig) as bus:
        bus.send(std(0x000, b"\x82\x00"))  # reset communication: a boot-up each
        assert set(recv_id(bus, {0x701, 0x702})) == {0x701, 0x702}
        bus.send(std(0x000, b"\x01\x00"))  # NMT start: TPDO1 on every SYNC

        def cycle() -> None:
            bus.send(std(0x80))
            assert set(recv_id(bus, {0x181, 0x182})) == {0x181, 0x182}
            bus.send(std(0x201, b"\x00\x00\x00\x00"))
            bus.send(std(0x202, b"\x00\x00\x00\x00"))

        for _ in range(20):  # first-time paths (caches, the scenario's placement)
            cycle()
        gc.collect()
        gc.disable()
        try:
            for _ in range(300):
                cycle()
            assert gc.collect() == 0
        finally:
            gc.enable()
