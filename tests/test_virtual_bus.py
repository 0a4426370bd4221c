"""VirtualBus as a python-can interface: back-to-back, registry, periodic sends, canopen SDO."""

from __future__ import annotations

import gc
import threading
from collections.abc import Iterator

import can
import canopen
import pytest
from canopen.objectdictionary import UNSIGNED8, UNSIGNED32, ODVariable

from virtual_bus.bus import VirtualBus, named_medium
from virtual_bus.errors import VirtualBusInitializationError, VirtualBusOperationError
from virtual_bus.medium import Medium
from virtual_bus.port import Port

_counter = iter(range(1_000_000))


@pytest.fixture
def channel() -> str:
    return f"test-vb-{next(_counter)}"


@pytest.fixture(params=["lockstep", "wall"])
def pair(request: pytest.FixtureRequest, channel: str) -> Iterator[tuple[can.BusABC, can.BusABC]]:
    a = can.Bus(interface="virtual_bus", channel=channel, clock=request.param)
    b = can.Bus(interface="virtual_bus", channel=channel)
    yield a, b
    a.shutdown()
    b.shutdown()


def test_entry_point_gives_our_class(channel: str) -> None:
    with can.Bus(interface="virtual_bus", channel=channel) as bus:
        assert isinstance(bus, VirtualBus)
        assert "lockstep" in bus.channel_info
        assert bus.state == can.BusState.ACTIVE


def test_back_to_back(pair: tuple[can.BusABC, can.BusABC]) -> None:
    a, b = pair
    sent = [
        can.Message(arbitration_id=0x100 + i, is_extended_id=False, data=[i] * (i % 9))
        for i in range(20)
    ]
    sent.append(can.Message(arbitration_id=0x1ABCDEF0, is_extended_id=True, data=[1, 2]))
    sent.append(
        can.Message(arbitration_id=0x7FF, is_extended_id=False, is_remote_frame=True, dlc=4)
    )
    for msg in sent:
        a.send(msg)
    got = [b.recv(timeout=5.0) for _ in sent]
    assert all(m is not None for m in got)
    for tx, rx in zip(sent, got, strict=True):
        assert rx is not None
        assert tx.equals(rx, timestamp_delta=None, check_channel=False)
        assert rx.is_rx
    stamps = [m.timestamp for m in got if m is not None]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    assert a.recv(timeout=0) is None  # own frames not received
    assert b.recv(timeout=0.01) is None


def test_filters_are_applied_by_busabc(channel: str) -> None:
    with (
        can.Bus(interface="virtual_bus", channel=channel) as a,
        can.Bus(
            interface="virtual_bus",
            channel=channel,
            can_filters=[{"can_id": 0x180, "can_mask": 0x780}],
        ) as b,
    ):
        for can_id in (0x201, 0x181, 0x702, 0x182):
            a.send(can.Message(arbitration_id=can_id, is_extended_id=False))
        got = [b.recv(timeout=1.0) for _ in range(2)]  # frames are queued: no wait
        assert [m.arbitration_id for m in got if m is not None] == [0x181, 0x182]
        assert b.recv(timeout=0) is None


def test_receive_own_messages(channel: str) -> None:
    with can.Bus(interface="virtual_bus", channel=channel, receive_own_messages=True) as a:
        a.send(can.Message(arbitration_id=0x5, is_extended_id=False))
        echo = a.recv(timeout=0)
        assert echo is not None and echo.arbitration_id == 0x5 and not echo.is_rx


def test_shutdown_is_idempotent_and_send_after_it_raises(channel: str) -> None:
    bus = can.Bus(interface="virtual_bus", channel=channel)
    bus.shutdown()
    bus.shutdown()
    with pytest.raises(can.CanOperationError):
        bus.send(can.Message(arbitration_id=1, is_extended_id=False))
    with pytest.raises(can.CanOperationError):
        bus.recv(timeout=0)


def test_named_media_are_shared_and_weakly_held(channel: str) -> None:
    a = can.Bus(interface="virtual_bus", channel=channel, bitrate=500_000)
    b = can.Bus(interface="virtual_bus", channel=channel)
    assert isinstance(a, VirtualBus) and isinstance(b, VirtualBus)
    assert a.medium is b.medium and a.medium is not None and a.medium.bitrate == 500_000
    with pytest.raises(VirtualBusInitializationError, match="bitrate"):
        can.Bus(interface="virtual_bus", channel=channel, bitrate=250_000)
    a.shutdown()
    b.shutdown()
    del a, b
    gc.collect()
    assert named_medium(channel) is None


def test_explicit_medium(channel: str) -> None:
    medium = Medium(name="explicit")
    got: list[can.Message] = []
    Port(medium, got.append)
    with can.Bus(interface="virtual_bus", channel=channel, medium=medium) as bus:
        bus.send(can.Message(arbitration_id=0x42, is_extended_id=False))
        medium.advance_to(1_000_000)
    assert [m.arbitration_id for m in got] == [0x42]
    assert got[0].channel == "explicit"


def test_bad_channel_and_missing_broker() -> None:
    with pytest.raises(VirtualBusInitializationError):
        can.Bus(interface="virtual_bus", channel="/nonexistent/dir/broker.sock")
    with pytest.raises(VirtualBusInitializationError):
        can.Bus(interface="virtual_bus", channel="")
    with pytest.raises(VirtualBusInitializationError, match="clock"):
        can.Bus(interface="virtual_bus", channel="bad-clock", clock="sundial")


def test_recv_in_lockstep_waits_for_another_thread(channel: str) -> None:
    with (
        can.Bus(interface="virtual_bus", channel=channel) as a,
        can.Bus(interface="virtual_bus", channel=channel) as b,
    ):
        sender = threading.Timer(
            0.05, lambda: a.send(can.Message(arbitration_id=0x7, is_extended_id=False))
        )
        sender.start()
        msg = b.recv(timeout=10.0)
        sender.join()
        assert msg is not None and msg.arbitration_id == 0x7


def test_send_periodic_on_the_simulated_clock(channel: str) -> None:
    with (
        can.Bus(interface="virtual_bus", channel=channel) as host,
        can.Bus(interface="virtual_bus", channel=channel) as rx,
    ):
        assert isinstance(host, VirtualBus) and host.medium is not None
        medium = host.medium
        sync = can.Message(arbitration_id=0x80, is_extended_id=False)
        task = host.send_periodic(sync, 0.001)
        assert isinstance(task, can.ModifiableCyclicTaskABC)
        medium.advance_to(10_000_000)
        stamps = []
        while (m := rx.recv(timeout=0)) is not None:
            stamps.append(round(m.timestamp * 1e9))
        frame_ns = medium.frame_time_ns(sync)
        assert stamps == [k * 1_000_000 + frame_ns for k in range(11)]
        task.modify_data(can.Message(arbitration_id=0x80, is_extended_id=False, data=[9]))
        medium.advance_to(11_000_000)
        last = rx.recv(timeout=0)
        assert last is not None and last.data == bytearray([9])
        task.stop()
        medium.advance_to(20_000_000)
        assert rx.recv(timeout=0) is None


def test_send_periodic_duration_and_restart(channel: str) -> None:
    with (
        can.Bus(interface="virtual_bus", channel=channel) as host,
        can.Bus(interface="virtual_bus", channel=channel) as rx,
    ):
        assert isinstance(host, VirtualBus) and host.medium is not None
        task = host.send_periodic(
            can.Message(arbitration_id=0x1, is_extended_id=False), 0.001, duration=0.0045
        )
        host.medium.advance_to(10_000_000)
        count = 0
        while rx.recv(timeout=0) is not None:
            count += 1
        assert count == 5  # t = 0, 1, 2, 3, 4 ms
        assert isinstance(task, can.RestartableCyclicTaskABC)
        task.start()
        host.medium.advance_to(10_500_000)
        assert rx.recv(timeout=0) is not None
        host.stop_all_periodic_tasks()


def _device_od() -> canopen.ObjectDictionary:
    od = canopen.ObjectDictionary()
    device_type = ODVariable("Device type", 0x1000)
    device_type.data_type = UNSIGNED32
    device_type.access_type = "ro"
    device_type.default = 0x00020192
    od.add_object(device_type)
    mode = ODVariable("Modes of operation", 0x6060)
    mode.data_type = UNSIGNED8
    mode.access_type = "rw"
    mode.default = 0
    od.add_object(mode)
    return od


def test_canopen_sdo_between_two_buses_in_lockstep(channel: str) -> None:
    master_bus = can.Bus(interface="virtual_bus", channel=channel)
    slave_bus = can.Bus(interface="virtual_bus", channel=channel)
    assert isinstance(master_bus, VirtualBus) and master_bus.medium is not None
    master = canopen.Network(master_bus)
    slave = canopen.Network(slave_bus)
    master.NOTIFIER_CYCLE = slave.NOTIFIER_CYCLE = 0.05  # quick disconnect
    master.connect()
    slave.connect()
    try:
        slave.add_node(canopen.LocalNode(5, _device_od()))
        node = master.add_node(5, _device_od())
        assert node.sdo.upload(0x1000, 0) == (0x00020192).to_bytes(4, "little")
        node.sdo["Modes of operation"].raw = 10
        assert node.sdo["Modes of operation"].raw == 10
        # 3 expedited transfers = 6 frames of 8 bytes, back to back on the simulated bus; the
        # main thread's clock followed its sends (the last request went out after 4 frames),
        # not the notifier threads' receives
        medium = master_bus.medium
        assert 6 * 100_000 < medium.event_time_ns <= 6 * 135_000
        assert 4 * 100_000 < medium.now_ns() <= 4 * 135_000
    finally:
        master.disconnect()
        slave.disconnect()


def test_bus_off_send_raises_operation_error(channel: str) -> None:
    bus = can.Bus(
        interface="virtual_bus",
        channel=channel,
        faults=[{"kind": "bus_off", "start": 0.001, "end": 0.002}],
    )
    try:
        assert isinstance(bus, VirtualBus) and bus.medium is not None
        bus.medium.advance_to(1_000_000)
        assert bus.state == can.BusState.ERROR
        with pytest.raises(VirtualBusOperationError) as info:
            bus.send(can.Message(arbitration_id=1, is_extended_id=False))
        assert isinstance(info.value, can.CanOperationError)
        bus.medium.advance_to(2_000_000)
        assert bus.state == can.BusState.ACTIVE
        bus.send(can.Message(arbitration_id=1, is_extended_id=False))
    finally:
        bus.shutdown()


def test_faults_only_when_creating_the_channel(channel: str) -> None:
    with (
        can.Bus(interface="virtual_bus", channel=channel),
        pytest.raises(VirtualBusInitializationError, match="faults"),
    ):
        can.Bus(interface="virtual_bus", channel=channel, faults=[])
    with pytest.raises(VirtualBusInitializationError, match=r"faults\[0\]\.kind"):
        can.Bus(interface="virtual_bus", channel=channel + "x", faults=[{"kind": "meteor"}])
