"""``virtual_bus`` keeps the contracts python-can and canopen users rely on of an interface.

Each test opens real ``can.Bus(interface="virtual_bus")`` buses in the modes the contract
concerns: in-process lockstep, in-process wall clock, and through a broker on a Unix socket.
Every wait has a deadline; nothing asserts on how long something took.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import canopen
import pytest
from bus_helpers import std, wait_for

from virtual_bus.broker import Broker
from virtual_bus.bus import VirtualBus
from virtual_bus.errors import VirtualBusInitializationError
from virtual_bus.medium import Medium

Opener = Callable[..., can.BusABC]


def _broker(path: Path) -> Iterator[Opener]:
    medium = Medium(clock="wall", name=str(path))
    broker = Broker(str(path), medium)
    broker.start()
    opened = 0

    def open_bus(**kw: object) -> can.BusABC:
        nonlocal opened
        bus = can.Bus(interface="virtual_bus", channel=str(path), **kw)
        opened += 1
        assert wait_for(lambda: broker.client_count >= opened)
        return bus

    yield open_bus
    broker.close()
    medium.close()


@pytest.fixture(params=["lockstep", "wall", "broker"])
def open_bus(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Opener]:
    """Opens buses on one channel of the mode under test."""
    mode = request.param
    if mode == "broker":
        yield from _broker(tmp_path / "bus.sock")
        return
    channel = f"conformance-{mode}-{request.node.name}"

    def open_in_process(**kw: object) -> can.BusABC:
        return can.Bus(interface="virtual_bus", channel=channel, clock=mode, **kw)

    yield open_in_process


@pytest.fixture(params=["wall", "broker"])
def open_wall_bus(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Opener]:
    """Opens buses on one wall-clock channel: in-process or through a broker."""
    if request.param == "broker":
        yield from _broker(tmp_path / "bus.sock")
        return
    channel = f"conformance-wall-{request.node.name}"
    yield lambda **kw: can.Bus(interface="virtual_bus", channel=channel, clock="wall", **kw)


def test_every_receiver_gets_its_own_message(open_bus: Opener) -> None:
    """Defect 1: two receivers of one frame got the same object."""
    with open_bus() as tx, open_bus() as rx1, open_bus() as rx2:
        tx.send(std(0x123, b"\x01\x02"))
        m1, m2 = rx1.recv(5.0), rx2.recv(5.0)
        assert m1 is not None and m2 is not None
        assert m1 is not m2
        m1.data[0] = 0xFF
        assert m2.data == bytearray(b"\x01\x02")


def test_recv_after_shutdown_raises_even_with_frames_queued(open_bus: Opener) -> None:
    """Defect 2: recv() after shutdown() returned frames still queued."""
    with open_bus() as tx:
        rx = open_bus()
        tx.send(std(0x10, b"\x01"))
        tx.send(std(0x11, b"\x02"))
        assert rx.recv(5.0) is not None
        threading.Event().wait(0.05)  # wall clock: the second frame reaches rx's queue
        rx.shutdown()  # the queued frame must not come out now
        with pytest.raises(can.CanOperationError):
            rx.recv(0)
        with pytest.raises(can.CanOperationError):
            rx.recv(0.1)


def test_a_waiting_recv_returns_none_when_the_bus_shuts_down(open_bus: Opener) -> None:
    """Defect 3: a recv() waiting in another thread raised when the bus was shut down."""
    bus = open_bus()
    outcome: list[object] = []
    started = threading.Event()

    def receive() -> None:
        started.set()
        try:
            outcome.append(bus.recv(1.0))
        except Exception as exc:
            outcome.append(exc)

    thread = threading.Thread(target=receive)
    thread.start()
    assert started.wait(5.0)
    threading.Event().wait(0.2)  # the receive reaches its wait
    bus.shutdown()
    thread.join(10.0)
    assert outcome == [None]


def test_a_notifier_stopped_after_its_bus_shut_down_has_no_error(open_bus: Opener) -> None:
    """Defect 3, as can.Notifier sees it."""
    bus = open_bus()
    notifier = can.Notifier(bus, [can.BufferedReader()], timeout=2.0)
    try:
        threading.Event().wait(0.2)  # the notifier's thread is in recv()
        bus.shutdown()
    finally:
        notifier.stop()
    assert notifier.exception is None


def test_canopen_network_disconnects_cleanly_after_its_bus_shut_down(open_bus: Opener) -> None:
    """Defect 3, as canopen sees it: Network.disconnect() re-raised the notifier's error."""
    network = canopen.Network(open_bus())
    network.connect()
    assert network.bus is not None
    threading.Event().wait(0.2)  # its notifier's thread is in recv()
    network.bus.shutdown()
    network.disconnect()  # raised "port ... is closed" / "broker ... closed the connection"


def test_one_senders_frames_arrive_in_send_order(open_wall_bus: Opener) -> None:
    """Defect 4: back-to-back frames of one sender arrived sorted by id (arbitration)."""
    ids = list(range(0x140, 0x100, -1))  # 64 descending ids
    with open_wall_bus() as tx, open_wall_bus() as rx:
        for can_id in ids:
            tx.send(std(can_id, b"\x00" * 8))
        got = [rx.recv(5.0) for _ in ids]
        assert [m.arbitration_id for m in got if m is not None] == ids


def test_frames_of_different_senders_still_arbitrate() -> None:
    """The fifo is per sender: frames of two senders contending at one instant go lowest id
    first, each sender's own frames in its send order (lockstep: sends in one timer callback
    enter arbitration at one instant)."""
    medium = Medium(name="arbitration")
    try:
        with (VirtualBus("a", medium=medium) as a, VirtualBus("b", medium=medium) as b,
              VirtualBus("rx", medium=medium) as rx):

            def contend() -> None:
                a.send(std(0x210))
                a.send(std(0x200))
                b.send(std(0x100))

            medium.schedule(1_000, contend)
            medium.advance_to(1_000)
            got = [rx.recv(1.0) for _ in range(3)]
            assert [m.arbitration_id for m in got if m is not None] == [0x100, 0x210, 0x200]
    finally:
        medium.close()


@pytest.mark.parametrize("clock", ["lockstep", "wall"])
def test_numeric_channels_through_can_bus(clock: str) -> None:
    """Defect 5: python-can's config loader turns channel "1" into 1; it was refused."""
    with (can.Bus(interface="virtual_bus", channel="1", clock=clock) as a,
          can.Bus(interface="virtual_bus", channel=1, clock=clock) as b):
        assert a.channel == 1 and b.channel == 1
        a.send(std(0x42, b"\x07"))
        msg = b.recv(5.0)
        assert msg is not None and msg.data == bytearray(b"\x07")
        assert msg.channel == 1


def test_periodic_task_not_stored_stops_at_shutdown_lockstep() -> None:
    """Defect 6 (in-process): a send_periodic(store_task=False) task outlived its bus."""
    medium = Medium(name="periodic")
    try:
        rx = VirtualBus("rx", medium=medium)
        tx = VirtualBus("tx", medium=medium)
        tx.send_periodic(std(0x55), 0.001, store_task=False)
        medium.advance_to(medium.now_ns() + 3_500_000)
        sent = 0
        while rx.recv(0) is not None:
            sent += 1
        assert sent == 4
        tx.shutdown()
        medium.advance_to(medium.now_ns() + 10_000_000)
        assert rx.recv(0) is None
        rx.shutdown()
    finally:
        medium.close()


def test_periodic_task_not_stored_stops_at_shutdown_wall(open_wall_bus: Opener) -> None:
    """Defect 6 (wall clock, broker): no frame of the task once its bus is shut down."""
    rx = open_wall_bus()
    tx = open_wall_bus()
    try:
        tx.send_periodic(std(0x56), 0.002, store_task=False)
        assert rx.recv(5.0) is not None
        tx.shutdown()
        threading.Event().wait(0.05)  # a frame already under way may still arrive
        while rx.recv(0) is not None:
            pass
        assert rx.recv(0.1) is None
    finally:
        tx.shutdown()
        rx.shutdown()


def test_python_can_timing_argument_gives_the_bitrate() -> None:
    """Defect 7: ``timing`` is python-can's BitTiming; ours is ``frame_timing``."""
    timing = can.BitTiming.from_sample_point(f_clock=80_000_000, bitrate=500_000,
                                             sample_point=87.5)
    with can.Bus(interface="virtual_bus", channel="bit-timing", timing=timing,
                 frame_timing="worst") as bus:
        assert isinstance(bus, VirtualBus) and bus.medium is not None
        assert (bus.medium.bitrate, bus.medium.frame_timing) == (500_000, "worst")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"timing": "worst"}, "timing must be a can.BitTiming"),
        ({"timing": can.BitTimingFd.from_sample_point(
            f_clock=80_000_000, nom_bitrate=500_000, nom_sample_point=80.0,
            data_bitrate=2_000_000, data_sample_point=80.0)}, "CAN FD"),
        ({"frame_timing": "fast"}, "frame_timing must be"),
        ({"bitrate": "fast"}, "bitrate must be a positive int"),
        ({"bitrate": 250_000, "timing": can.BitTiming.from_sample_point(
            f_clock=80_000_000, bitrate=500_000, sample_point=87.5)}, "contradicts"),
        ({"clock": 3}, "clock must be"),
        ({"seed": 1.5}, "seed must be an int"),
        ({"channel": 1.5}, "channel must be"),
    ],
)
def test_bad_options_raise_initialization_error(kwargs: dict[str, object], match: str) -> None:
    """Defect 7: the compiled build raised a bare TypeError where the source build raised
    VirtualBusInitializationError (tests/test_native.py runs the suite's compiled build)."""
    kw: dict[str, object] = {"channel": "bad-options", **kwargs}
    with pytest.raises(VirtualBusInitializationError, match=match):
        can.Bus(interface="virtual_bus", **kw)


def test_receive_own_messages_in_every_mode(open_bus: Opener) -> None:
    """``receive_own_messages``: the sender gets its frame back (``is_rx`` false) at its end,
    through a broker too (an option record asks the broker for the echo)."""
    with open_bus(receive_own_messages=True) as tx, open_bus() as rx:
        tx.send(std(0x77, b"\x05"))
        own, other = tx.recv(5.0), rx.recv(5.0)
        assert own is not None and other is not None
        assert (own.arbitration_id, own.is_rx, other.is_rx) == (0x77, False, True)
        assert own.timestamp == other.timestamp
        assert rx.recv(0.05) is None and tx.recv(0.05) is None
