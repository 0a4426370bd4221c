"""Fault injection: every kind is seeded and deterministic; specs fail with dotted paths."""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Any

import can
import pytest
from can.interfaces.socketcan import constants as sc
from can.interfaces.socketcan.socketcan import build_can_frame, dissect_can_frame

from virtual_bus.errors import SpecError, VirtualBusOperationError
from virtual_bus.faults import (
    CAN_ERR_BUSERROR,
    CAN_ERR_BUSOFF,
    CAN_ERR_PROT,
    CAN_ERR_RESTARTED,
    BabbleFault,
    BusOffFault,
    DropFault,
    error_frame,
    fault_from_mapping,
    faults_from_sequence,
)
from virtual_bus.medium import Medium, Timing
from virtual_bus.port import Port

Record = tuple[int, int, bool, bytes]
IDS = (0x181, 0x182, 0x281)


def run(
    faults: Sequence[dict[str, Any]], seed: int = 7, until_ms: int = 20, timing: Timing = "worst"
) -> tuple[list[Record], Medium]:
    """Every 100 µs each of IDS is sent by its own device; returns what a receiver saw."""
    medium = Medium(
        frame_timing=timing,
        faults=faults_from_sequence(faults, "rig.bus_faults"),
        seed=seed,
    )
    seen: list[Record] = []
    Port(
        medium,
        lambda m: seen.append(
            (round(m.timestamp * 1e9), m.arbitration_id, m.is_error_frame, bytes(m.data))
        ),
    )
    senders = {can_id: Port(medium) for can_id in IDS}
    counter = [0]

    def tick() -> None:
        counter[0] += 1
        for can_id, port in senders.items():
            port.send(
                can.Message(
                    arbitration_id=can_id,
                    is_extended_id=False,
                    data=counter[0].to_bytes(2, "little"),
                )
            )
        medium.schedule(medium.event_time_ns + 400_000, tick)

    medium.schedule(0, tick)
    medium.advance_to(until_ms * 1_000_000)
    return seen, medium


def data_frames(seen: list[Record], can_id: int) -> list[Record]:
    return [r for r in seen if r[1] == can_id and not r[2]]


ALL_KINDS = [
    [{"kind": "drop", "ids": [0x181], "probability": 0.5}],
    [{"kind": "delay", "id_range": [0x180, 0x1FF], "delay": 0.00025, "start": 0.005}],
    [{"kind": "corrupt", "ids": [0x282, 0x281], "probability": 0.3}],
    [{"kind": "bus_off", "start": 0.004, "end": 0.006}],
    [{"kind": "babble", "id": 0x001, "start": 0.002, "end": 0.004}],
    [{"kind": "babble", "id": 0x7F0, "rate": 5000.0, "data": [1, 2]}],
]


@pytest.mark.parametrize("faults", ALL_KINDS, ids=lambda f: f[0]["kind"])
def test_same_seed_same_outcome(faults: list[dict[str, Any]]) -> None:
    first, m1 = run(faults)
    second, m2 = run(faults)
    assert first == second
    assert m1.load_report() == m2.load_report()
    clean, _ = run([])
    assert first != clean  # the fault did something


def test_probabilistic_drop_depends_on_seed() -> None:
    fault = [{"kind": "drop", "ids": [0x181], "probability": 0.5}]
    a, _ = run(fault, seed=1)
    b, _ = run(fault, seed=2)
    n = len(data_frames(run([])[0], 0x181))
    assert 0 < len(data_frames(a, 0x181)) < n
    assert data_frames(a, 0x181) != data_frames(b, 0x181)
    assert len(data_frames(a, 0x182)) == n


def test_drop_in_window_only() -> None:
    seen, medium = run([{"kind": "drop", "ids": [0x182], "start": 0.004, "end": 0.008}])
    stamps = [t for t, *_ in data_frames(seen, 0x182)]
    assert stamps and not any(4_000_000 <= t < 8_000_000 for t in stamps)
    assert any(t < 4_000_000 for t in stamps) and any(t > 8_000_000 for t in stamps)
    assert medium.load_report().lost_frames == 10


def test_delay_shifts_matching_frames() -> None:
    late, _ = run([{"kind": "delay", "ids": [0x281], "delay": 0.0002}])
    # sent at each 400 µs tick, it enters arbitration 200 µs later on an idle bus: +75 µs
    shifted = [t for t, *_ in data_frames(late, 0x281)]
    assert shifted == [k * 400_000 + 200_000 + 75_000 for k in range(len(shifted))]
    assert len(shifted) == 50


def test_corruption_gives_socketcan_error_frames() -> None:
    seen, medium = run([{"kind": "corrupt", "ids": [0x181]}], until_ms=2)
    assert not data_frames(seen, 0x181)
    errors = [r for r in seen if r[2]]
    assert len(errors) == 5
    assert all(
        r[1] == CAN_ERR_PROT | CAN_ERR_BUSERROR and len(r[3]) == 8 and r[3][3] == 0x08
        for r in errors
    )
    assert medium.load_report().error_frames == 5


def test_bus_off_window() -> None:
    seen, _ = run([{"kind": "bus_off", "start": 0.004, "end": 0.006}])
    errors = [(t, i) for t, i, err, _ in seen if err]
    assert errors == [(4_000_000, CAN_ERR_BUSOFF), (6_000_000, CAN_ERR_RESTARTED)]
    assert not [r for r in seen if not r[2] and 4_000_000 <= r[0] < 6_000_000]
    assert [r for r in seen if not r[2] and r[0] > 6_000_000]


def test_bus_off_makes_strict_send_raise_and_device_send_lose() -> None:
    medium = Medium(
        faults=(BusOffFault.from_mapping({"kind": "bus_off", "start": 0.0, "end": 0.001}, "f"),)
    )
    host = Port(medium, strict=True)
    device = Port(medium)
    medium.advance_to(1)
    with pytest.raises(VirtualBusOperationError, match="bus-off"):
        host.send(can.Message(arbitration_id=1, is_extended_id=False))
    device.send(can.Message(arbitration_id=2, is_extended_id=False))
    assert medium.load_report().lost_frames == 1


def test_back_to_back_babbler_starves_higher_ids() -> None:
    seen, medium = run([{"kind": "babble", "id": 0x001, "start": 0.002, "end": 0.004}])
    in_window = [r for r in seen if 2_100_000 <= r[0] < 4_000_000]
    assert in_window and all(r[1] == 0x001 for r in in_window)
    stamps = [r[0] for r in in_window]
    frame_ns = 55_000 + 80_000
    assert all(b - a == frame_ns for a, b in itertools.pairwise(stamps))
    after = [r for r in seen if r[0] > 4_200_000]
    assert {r[1] for r in after} == set(IDS)
    assert medium.load_report().seconds[0].busy_ns > 2_000_000


def test_babbler_at_a_rate() -> None:
    seen, _ = run(
        [
            {
                "kind": "babble",
                "id": 0x7F0,
                "rate": 5000.0,
                "data": [1, 2],
                "start": 0.001,
                "end": 0.003,
            }
        ]
    )
    babble = [r for r in seen if r[1] == 0x7F0]
    assert len(babble) == 10 and all(r[3] == b"\x01\x02" for r in babble)


def test_error_frames_match_socketcan() -> None:
    for kind, klass in (
        ("crc", CAN_ERR_PROT | CAN_ERR_BUSERROR),
        ("bus_off", CAN_ERR_BUSOFF),
        ("restarted", CAN_ERR_RESTARTED),
    ):
        msg = error_frame(kind)  # type: ignore[arg-type]
        can_id, dlc, _flags, data = dissect_can_frame(build_can_frame(msg))
        assert can_id & sc.CAN_ERR_FLAG and not can_id & sc.CAN_EFF_FLAG
        assert can_id & 0x1FFFFFFF == klass
        assert dlc == 8 and len(data) == 8
        assert msg.is_error_frame and not msg.is_extended_id and msg.arbitration_id == klass


@pytest.mark.parametrize(
    ("entry", "path"),
    [
        ({"kind": "drop", "ids": [0x181], "probabilty": 0.5}, "rig.bus_faults[0].probabilty"),
        ({"kind": "meteor"}, "rig.bus_faults[0].kind"),
        ({"kind": "drop", "probability": 1.5}, "rig.bus_faults[0].probability"),
        ({"kind": "drop", "ids": [0x181, "x"]}, "rig.bus_faults[0].ids[1]"),
        ({"kind": "drop", "id_range": [0x200, 0x100]}, "rig.bus_faults[0].id_range"),
        ({"kind": "drop", "start": 2.0, "end": 1.0}, "rig.bus_faults[0].end"),
        ({"kind": "delay", "ids": [1]}, "rig.bus_faults[0].delay"),
        ({"kind": "bus_off", "start": 1.0}, "rig.bus_faults[0].end"),
        ({"kind": "babble"}, "rig.bus_faults[0].id"),
        ({"kind": "babble", "id": 0x800}, "rig.bus_faults[0].id"),
        ({"kind": "babble", "id": 1, "rate": -1}, "rig.bus_faults[0].rate"),
        ({"kind": "babble", "id": 1, "data": [256]}, "rig.bus_faults[0].data"),
        ({"kind": "drop", "start": True}, "rig.bus_faults[0].start"),
        ("drop", "rig.bus_faults[0]"),
    ],
)
def test_bad_specs_name_their_path(entry: object, path: str) -> None:
    with pytest.raises(SpecError) as info:
        faults_from_sequence([entry], "rig.bus_faults")
    assert info.value.path == path
    assert info.value.problem


def test_spec_parsing() -> None:
    drop = fault_from_mapping(
        {
            "kind": "drop",
            "ids": [0x181],
            "id_range": [0x300, 0x30F],
            "probability": 0.25,
            "start": 1,
            "end": 2.5,
        },
        "f",
    )
    assert isinstance(drop, DropFault)
    assert drop.select.matches(0x181) and drop.select.matches(0x305)
    assert not drop.select.matches(0x182)
    assert drop.window.bounds_ns(0) == (1_000_000_000, 2_500_000_000)
    babble = fault_from_mapping({"kind": "babble", "id": 0x1FFFFFFF, "extended": True}, "f")
    assert isinstance(babble, BabbleFault) and babble.rate is None and babble.data == bytes(8)
    assert faults_from_sequence(None, "f") == ()
    with pytest.raises(SpecError):
        faults_from_sequence({"kind": "drop"}, "f")
