"""The safe stop's SDO phase against drives that refuse or ignore some requests.

A real python-can virtual bus; the responder thread plays the drives' SDO servers frame by
frame (CiA 301 expedited replies and aborts), which no simulated drive of the rig can be made
to do: refuse every request with an abort, or ignore one object only.
"""

from __future__ import annotations

import struct
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import can
import pytest

from cia402 import objects
from drivers.cia402.safe_stop import NodeOutcome, StopSettings, WallClock, run_safe_stop
from drivers.events import Level

#: what the responder does with a request for (node, index): None = no reply
Policy = Callable[[int, int], bytes | None]

ABORT_STATE: int = 0x08000022  # data cannot be transferred because of the device state
STATUSWORD_DISABLED: int = 0x0040  # switch on disabled


def reply(node: int, request: bytes, abort: int | None) -> bytes:
    """The expedited reply of a drive that is (now) in 'switch on disabled', or an abort."""
    head = request[1:4]
    if abort is not None:
        return b"\x80" + head + struct.pack("<I", abort)
    if request[0] == 0x40:  # upload: the statusword, 2 bytes
        return b"\x4b" + head + struct.pack("<H", STATUSWORD_DISABLED) + bytes(2)
    return b"\x60" + head + bytes(4)


@dataclass
class Responder:
    """Answers 0x600+n requests on its own bus end according to ``policy``; records them."""

    bus: can.BusABC
    policy: Callable[[int, bytes], bytes | None]
    requests: list[tuple[int, bytes]] = field(default_factory=list)
    nmt: list[bytes] = field(default_factory=list)
    _stop: threading.Event = field(default_factory=threading.Event)

    def serve(self) -> None:
        while True:
            msg = self.bus.recv(0.01)
            if msg is None:
                if self._stop.is_set():  # and every frame sent so far is read
                    return
                continue
            if msg.arbitration_id == objects.COB_NMT:
                self.nmt.append(bytes(msg.data))
                continue
            node = msg.arbitration_id - objects.COB_SDO_RX
            if not 1 <= node <= 127:
                continue
            self.requests.append((node, bytes(msg.data)))
            answer = self.policy(node, bytes(msg.data))
            if answer is not None:
                self.bus.send(can.Message(arbitration_id=objects.COB_SDO_TX + node, data=answer,
                                          is_extended_id=False))


class Events:
    def __init__(self) -> None:
        self.lines: list[tuple[Level, str]] = []

    def event(self, level: Level, source: str, text: str) -> None:
        self.lines.append((level, text))


@pytest.fixture
def buses(request: pytest.FixtureRequest) -> Iterator[tuple[can.BusABC, can.BusABC]]:
    channel = f"safe_stop_sdo_{request.node.name}"
    host = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    drives = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    yield host, drives
    host.shutdown()
    drives.shutdown()


def stop(
    buses: tuple[can.BusABC, can.BusABC], policy: Callable[[int, bytes], bytes | None],
    nodes: tuple[int, ...] = (1, 2), sdo_timeout_s: float = 0.05,
) -> tuple[list[NodeOutcome], Responder]:
    host, drives = buses
    responder = Responder(drives, policy)
    thread = threading.Thread(target=responder.serve, daemon=True)
    thread.start()
    try:
        outcomes = run_safe_stop(
            host,
            [(node, objects.COB_RPDO1 + node) for node in nodes],
            can.Message(arbitration_id=0x80, data=b"", is_extended_id=False),
            WallClock(),
            StopSettings(period_ns=1_000_000, sdo_timeout_ns=round(sdo_timeout_s * 1e9),
                         attempts=3, timeout_ns=2_000_000_000),
            Events(),
        )
    finally:
        responder._stop.set()
        thread.join()
    return outcomes, responder


def index_of(request: bytes) -> int:
    return int(struct.unpack_from("<H", request, 1)[0])


def test_a_drive_refusing_every_sdo_ends_unconfirmed_and_the_others_are_stopped(
    buses: tuple[can.BusABC, can.BusABC],
) -> None:
    """Measured: an abort on the statusword read moved the node past the last step and the
    stop raised IndexError; later nodes got no SDO disable nor NMT pre-operational."""
    outcomes, responder = stop(
        buses, lambda node, req: reply(node, req, ABORT_STATE if node == 1 else None)
    )
    assert [(o.node_id, o.confirmed) for o in outcomes] == [(1, False), (2, True)]
    assert "statusword refused (SDO abort 0x08000022)" in outcomes[0].text
    assert outcomes[0].text.startswith("node 1: not confirmed")
    assert sorted(responder.nmt) == [bytes((0x80, 1)), bytes((0x80, 2))]
    disable = struct.pack("<H", 0)
    assert (2, b"\x2b\x40\x60\x00" + disable + bytes(2)) in responder.requests


def test_an_unanswered_write_still_gets_the_disable_sent_and_the_statusword_read(
    buses: tuple[can.BusABC, can.BusABC],
) -> None:
    """Measured: when 'target torque 0' got no reply after its attempts, the node was abandoned
    without the controlword 0x0000 write. Now the next steps still go out; the statusword
    read confirms the drive off, and the missed write is named in the outcome."""
    outcomes, responder = stop(
        buses,
        lambda node, req: None if index_of(req) == objects.TARGET_TORQUE.index
        else reply(node, req, None),
        nodes=(1,),
    )
    assert [(o.node_id, o.confirmed) for o in outcomes] == [(1, True)], outcomes
    assert "; no SDO reply to target torque 0 after 3 attempts" in outcomes[0].text
    indexes = [index_of(req) for _, req in responder.requests]
    assert indexes.count(objects.TARGET_TORQUE.index) == 3
    assert objects.CONTROLWORD.index in indexes
    assert indexes[-1] == objects.STATUSWORD.index
