"""psmc_hil.log.tap: TappedBus logs every frame both ways and otherwise behaves as its bus."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any, Literal

import can
import canopen
import pytest
from can.broadcastmanager import CyclicSendTaskABC

from psmc_hil.errors import ParameterError
from psmc_hil.log.tap import TappedBus


class Recorder:
    """A logger that keeps what it is given."""

    def __init__(self) -> None:
        self.frames: list[tuple[str, int, bytes, int]] = []
        self.events: list[tuple[int, str, str, int]] = []

    def frame(self, direction: Literal["rx", "tx"], msg: can.Message, t_ns: int) -> None:
        self.frames.append((direction, msg.arbitration_id, bytes(msg.data), t_ns))

    def event(self, level: int, name: str, text: str, t_ns: int) -> None:
        self.events.append((level, name, text, t_ns))


class Clock:
    def __init__(self) -> None:
        self.t = 1_000

    def __call__(self) -> int:
        self.t += 1_000
        return self.t


@pytest.fixture
def pair(request: pytest.FixtureRequest) -> Iterator[tuple[can.BusABC, can.BusABC]]:
    channel = f"tap-{request.node.name}"
    a = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    b = can.Bus(interface="virtual", channel=channel)
    yield a, b
    a.shutdown()
    b.shutdown()


def test_frames_are_logged_both_ways(pair: tuple[can.BusABC, can.BusABC]) -> None:
    inner, other = pair
    log, clock = Recorder(), Clock()
    bus = TappedBus(inner, log, clock)
    bus.send(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))
    assert other.recv(1.0) is not None
    other.send(
        can.Message(
            arbitration_id=0x181, data=b"\x01\x02", is_extended_id=False, timestamp=12.000000345
        )
    )
    got = bus.recv(1.0)
    assert got is not None and got.arbitration_id == 0x181
    tx, rx = log.frames
    assert tx == ("tx", 0x80, b"", 2_000)
    assert rx[:3] == ("rx", 0x181, b"\x01\x02")
    assert rx[3] == round(got.timestamp * 1e9)
    bus.shutdown()


def test_rx_stamp_now_uses_the_clock(pair: tuple[can.BusABC, can.BusABC]) -> None:
    inner, other = pair
    log, clock = Recorder(), Clock()
    bus = TappedBus(inner, log, clock, rx_stamp="now")
    other.send(can.Message(arbitration_id=0x701, data=b"\x05", is_extended_id=False))
    assert bus.recv(1.0) is not None
    assert log.frames == [("rx", 0x701, b"\x05", 2_000)]
    with pytest.raises(ParameterError):
        TappedBus(inner, log, clock, rx_stamp="kernel")  # type: ignore[arg-type]
    bus.shutdown()


def test_failed_send_is_not_logged() -> None:
    class Refusing(can.BusABC):
        def __init__(self) -> None:
            super().__init__(channel="x")

        def send(self, msg: can.Message, timeout: float | None = None) -> None:
            raise can.CanOperationError("bus-off")

    log = Recorder()
    bus = TappedBus(Refusing(), log, Clock())
    with pytest.raises(can.CanOperationError):
        bus.send(can.Message(arbitration_id=1))
    assert log.frames == []
    bus.shutdown()


def test_filters_state_and_shutdown_go_to_the_inner_bus(
    pair: tuple[can.BusABC, can.BusABC],
) -> None:
    inner, other = pair
    inner.set_filters([{"can_id": 0x181, "can_mask": 0x7FF}])
    log = Recorder()
    bus = TappedBus(inner, log, Clock())
    assert bus.filters == inner.filters  # wrapping keeps the inner bus's filters
    other.send(can.Message(arbitration_id=0x182, is_extended_id=False))
    other.send(can.Message(arbitration_id=0x181, is_extended_id=False))
    got = bus.recv(1.0)
    assert got is not None and got.arbitration_id == 0x181
    bus.filters = None
    assert inner.filters is None
    assert bus.state == inner.state
    bus.shutdown()
    bus.shutdown()  # idempotent
    with pytest.raises(can.CanOperationError):
        inner.send(can.Message(arbitration_id=1))


def test_thread_periodic_frames_are_logged(pair: tuple[can.BusABC, can.BusABC]) -> None:
    inner, _other = pair
    log = Recorder()
    bus = TappedBus(inner, log, Clock())
    task = bus.send_periodic(can.Message(arbitration_id=0x80, is_extended_id=False), 0.002)
    deadline = time.monotonic() + 10
    while len(log.frames) < 3 and time.monotonic() < deadline:
        time.sleep(0.005)
    task.stop()
    assert len(log.frames) >= 3 and {f[:2] for f in log.frames} == {("tx", 0x80)}
    bus.shutdown()


class KernelTask(CyclicSendTaskABC):
    def __init__(self, messages: Sequence[can.Message] | can.Message, period: float) -> None:
        super().__init__(messages, period)
        self.stopped = False

    def stop(self) -> None:
        self.stopped = True


class KernelBus(can.BusABC):
    """Stands in for SocketCAN's broadcast manager: periodic frames never pass send()."""

    def __init__(self) -> None:
        self.sent: list[can.Message] = []
        self.rx: list[can.Message] = []
        self.tasks: list[KernelTask] = []
        super().__init__(channel="kernel0")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return (self.rx.pop(0) if self.rx else None), False

    def _send_periodic_internal(
        self,
        msgs: Sequence[can.Message] | can.Message,
        period: float,
        duration: float | None = None,
        autostart: bool = True,
        modifier_callback: Callable[[can.Message], None] | None = None,
    ) -> Any:
        task = KernelTask(msgs, period)
        self.tasks.append(task)
        return task


def test_kernel_periodic_is_announced_and_its_echoes_logged_as_tx() -> None:
    inner, log = KernelBus(), Recorder()
    bus = TappedBus(inner, log, Clock())
    task = bus.send_periodic(can.Message(arbitration_id=0x80, is_extended_id=False), 0.001)
    assert len(inner.tasks) == 1 and inner.sent == []
    assert "periodic 0x080 every 1.000 ms" in log.events[0][2]
    inner.rx += [
        can.Message(arbitration_id=0x80, is_rx=False, timestamp=2.5, is_extended_id=False),
        can.Message(arbitration_id=0x201, is_rx=False, timestamp=2.6, is_extended_id=False),
        can.Message(arbitration_id=0x181, timestamp=2.7, is_extended_id=False),
    ]
    for _ in range(3):
        assert bus.recv(0) is not None
    assert [(*f[:2], f[3]) for f in log.frames] == [
        ("tx", 0x80, 2_500_000_000),
        ("rx", 0x181, 2_700_000_000),
    ]
    task.stop()
    assert inner.tasks[0].stopped and "stopped" in log.events[-1][2]
    inner.rx.append(can.Message(arbitration_id=0x80, is_rx=False, timestamp=3.0))
    bus.recv(0)
    assert len(log.frames) == 2  # no kernel task any more: an echo is not logged
    bus.shutdown()


def test_canopen_network_runs_over_the_tap(pair: tuple[can.BusABC, can.BusABC]) -> None:
    inner, other = pair
    od = canopen.ObjectDictionary()
    var = canopen.objectdictionary.ODVariable("rated torque", 0x6076, 0)
    var.data_type = canopen.objectdictionary.UNSIGNED32
    var.access_type = "rw"
    var.default = 1270
    od.add_object(var)
    server_net = canopen.Network(bus=other)
    server_net.connect()
    server = canopen.LocalNode(5, od)
    server_net.add_node(server)
    log = Recorder()
    client_net = canopen.Network(bus=TappedBus(inner, log, Clock()))
    client_net.connect()
    try:
        node = client_net.add_node(5, od)
        assert node.sdo.upload(0x6076, 0) == (1270).to_bytes(4, "little")
    finally:
        client_net.disconnect()
        server_net.disconnect()
    assert [(d, i) for d, i, _data, _t in log.frames] == [("tx", 0x605), ("rx", 0x585)]
