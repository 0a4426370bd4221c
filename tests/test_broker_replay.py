"""A broker that was not run for a while replays that stretch of its bus as a real bus would
have run it: each client frame at its send time, a device's reply at its event's time, not
all of it stacked into the time after (which made a 1.2 ms stall cost three cycles)."""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
from bus_helpers import std, wait_for

from virtual_bus.broker import Broker, encode_record
from virtual_bus.medium import Medium
from virtual_bus.port import Port

MS = 1_000_000
REPLY_AFTER_NS = 30_000


@pytest.fixture
def served(tmp_path: Path) -> Iterator[tuple[Broker, Medium]]:
    sock = tmp_path / "bus.sock"
    medium = Medium(clock="wall", name=str(sock))
    broker = Broker(str(sock), medium)
    broker.start()
    yield broker, medium
    broker.close()
    medium.close()


def _hold(medium: Medium, at_ns: int, for_ns: int) -> None:
    """Keep the broker's thread busy from ``at_ns`` for ``for_ns`` (a stand-in for a machine
    that does not run it)."""

    def busy() -> None:
        end = time.monotonic_ns() + for_ns
        while time.monotonic_ns() < end:
            pass

    medium.schedule(at_ns, busy)


def _start(medium: Medium, msg: can.Message) -> int:
    """A received frame's start on the bus, monotonic ns."""
    return round(msg.timestamp * 1e9) - medium._epoch_offset_ns - medium.frame_time_ns(msg)


def _sent_during_a_hold(
    broker: Broker, records: list[tuple[can.Message, int]], count: int
) -> tuple[int, list[can.Message]]:
    """Hold the broker's thread 4 ms from ``held``; 2 ms into it, send ``records`` (a frame
    and its send time after ``held``, ns) as a raw client; return ``held`` and the first
    ``count`` frames another client received."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as raw, can.Bus(
        interface="virtual_bus", channel=broker.path
    ) as rx:
        raw.connect(broker.path)
        assert wait_for(lambda: broker.client_count == 2)
        held = time.monotonic_ns() + 30 * MS
        _hold(broker.medium, held, 4 * MS)
        while time.monotonic_ns() < held + 2 * MS:
            time.sleep(0.0002)
        raw.sendall(b"".join(encode_record(msg, held + after) for msg, after in records))
        got = [rx.recv(timeout=5.0) for _ in range(count)]
    assert all(msg is not None for msg in got)
    return held, [msg for msg in got if msg is not None]


def test_frames_sent_while_the_broker_was_held_go_out_at_their_send_times(
    served: tuple[Broker, Medium],
) -> None:
    broker, medium = served
    held, (first, second) = _sent_during_a_hold(
        broker, [(std(0x080), MS), (std(0x081), 2 * MS)], 2
    )
    assert abs(_start(medium, first) - (held + MS)) < 5_000
    assert abs(_start(medium, second) - (held + 2 * MS)) < 5_000


def test_a_devices_reply_follows_its_event_not_the_moment_it_was_run(
    served: tuple[Broker, Medium],
) -> None:
    """An in-process device (as the simulated drives are) answers each frame 30 µs after its
    end by a timer on its own clock: after a hold, the reply still starts 30 µs after the
    frame it answers."""
    broker, medium = served
    device: list[Port] = []

    def answer(msg: can.Message) -> None:
        if msg.arbitration_id == 0x080:
            port = device[0]
            port.schedule(port.now_ns() + REPLY_AFTER_NS, lambda: port.send(std(0x181)))

    device.append(Port(medium, answer, name="device"))
    held, got = _sent_during_a_hold(broker, [(std(0x080), MS // 2)], 2)
    sync, reply = got
    assert sync.arbitration_id == 0x080 and reply.arbitration_id == 0x181
    sync_end = _start(medium, sync) + medium.frame_time_ns(sync)
    assert abs(_start(medium, sync) - (held + MS // 2)) < 5_000
    assert abs(_start(medium, reply) - (sync_end + REPLY_AFTER_NS)) < 5_000
