"""The virtual rig: specification from the gateway's YAML, drives + plant on a lockstep medium."""

from __future__ import annotations

import math
import struct
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import canopen
import pytest
import yaml

from cia402.objects import State
from psmc_hil.kinematics import PAPER_CENTER, FiveBar
from virtual_bus.bus import VirtualBus
from virtual_bus.drive_faults import EncoderGlitch, PowerCut, PowerCutMode
from virtual_bus.errors import SpecError
from virtual_bus.faults import DropFault
from virtual_bus.medium import Medium
from virtual_bus.plant_params import ForceWindow
from virtual_bus.port import Port
from virtual_bus.rig import Rig, create_medium, start_angles
from virtual_bus.spec import DEFAULT_EDS, RigSpec

ROOT = Path(__file__).resolve().parent.parent
MS = 1_000_000


def config(**rig: Any) -> dict[str, Any]:
    """A gateway mapping with two joints, as psmc_hil.config resolves it."""
    joint = {
        "counts_per_rev": 131072,
        "gear_ratio": 100,
        "sign": 1,
        "offset": 0.0,
        "torque_limit": 30.0,
    }
    return {
        "joints": [
            {"name": "left", "node_id": 1, **joint},
            {"name": "right", "node_id": 2, **joint},
        ],
        "rig": rig,
        "scenario": {"duration": 9.0, "events": []},
    }


# -- specification --------------------------------------------------------------------------------


def test_shipped_virtual_config_gives_two_drives_and_a_power_cut() -> None:
    mapping = yaml.safe_load((ROOT / "configs" / "virtual.yaml").read_text())
    spec = RigSpec.from_config_mapping(mapping)
    assert [d.node_id for d in spec.drives] == [1, 2]
    assert spec.faults == (PowerCut(1.8, 4.2, PowerCutMode.VOLTAGE),)
    assert spec.drives[0].eds == DEFAULT_EDS


def test_drive_overrides_and_scenario_events() -> None:
    mapping = config(
        drives=[{"efficiency": 0.8, "counts_per_rev": 4096}],
        bus_faults=[{"kind": "drop", "ids": [0x181], "probability": 1.0}],
        faults=[{"kind": "encoder_glitch", "start": 1.0, "increments": 100, "joint": 1}],
    )
    mapping["scenario"]["events"] = [
        {"kind": "jump", "t": 1.0, "offset": [0.01, 0.0]},
        {"kind": "force", "start": 2.0, "end": 2.5, "force": [5.0, 0.0]},
        {"kind": "power_cut", "start": 3.0, "end": 4.0, "mode": "undervoltage", "joint": 0},
    ]
    spec = RigSpec.from_config_mapping(mapping)
    assert spec.drives[0].efficiency == 0.8
    assert spec.drives[0].counts_per_rev == 4096
    assert spec.drives[1].counts_per_rev == 131072
    assert spec.faults == (
        EncoderGlitch(1.0, 100, 1),
        PowerCut(3.0, 4.0, PowerCutMode.UNDERVOLTAGE, 0),
    )
    assert len(spec.plant_events) == 1 and isinstance(spec.plant_events[0], ForceWindow)
    assert isinstance(spec.bus_faults[0], DropFault)


@pytest.mark.parametrize(
    ("change", "path"),
    [
        (lambda m: m["rig"].update(drives=[{"efficency": 0.9}]), "rig.drives[0].efficency"),
        (lambda m: m["rig"].update(drives=[{"efficiency": 1.5}]), "rig.drives[0].efficiency"),
        (lambda m: m["rig"].update(drives=[{}, {"node_id": 1}]), "rig.drives[1].node_id"),
        (lambda m: m["rig"].update(drives=[{}, {}, {}]), "rig.drives"),
        (lambda m: m["rig"].update(motors=[]), "rig.motors"),
        (lambda m: m["rig"].update(start=[0.0]), "rig.start"),
        (lambda m: m["rig"].update(faults=[{"kind": "fire"}]), "rig.faults[0].kind"),
        (
            lambda m: m["rig"].update(faults=[{"kind": "silent", "start": 2.0, "end": 1.0}]),
            "rig.faults[0].end",
        ),
        (lambda m: m["rig"].update(plant={"gear_ratio": -1}), "rig.plant.gear_ratio"),
        (lambda m: m["joints"][0].update(sign=0), "joints[0].sign"),
        (lambda m: m["joints"][1].pop("node_id"), "joints[1].node_id"),
        (
            lambda m: m["scenario"]["events"].append(
                {"kind": "overtemperature", "start": 1.0, "end": 2.0, "joint": 2}
            ),
            "scenario.events[0].joint",
        ),
        (
            lambda m: m["scenario"]["events"].append(
                {"kind": "power_cut", "start": 1.0, "end": 2.0, "mode": "brownout"}
            ),
            "scenario.events[0].mode",
        ),
        (
            lambda m: m["scenario"]["events"].append(
                {"kind": "encoder_glitch", "start": 1.0, "increments": 5, "size": 2}
            ),
            "scenario.events[0].size",
        ),
    ],
)
def test_bad_rig_values_name_their_key_path(change: Any, path: str) -> None:
    mapping = config()
    change(mapping)
    with pytest.raises(SpecError) as exc:
        RigSpec.from_config_mapping(mapping)
    assert exc.value.path == path


def test_unreachable_start_is_a_spec_error() -> None:
    spec = RigSpec.from_config_mapping(config(start=[0.0, 5.0]))
    with pytest.raises(SpecError) as exc:
        start_angles(spec)
    assert exc.value.path == "rig.start"


# -- lockstep rig -------------------------------------------------------------------------------


@pytest.fixture
def medium() -> Iterator[Medium]:
    medium = Medium(name="rig-test")
    yield medium
    medium.close()


def test_boot_and_start_pose_from_inverse_kinematics(medium: Medium) -> None:
    spec = RigSpec.from_config_mapping(config())
    tester = Port(medium, name="tester")
    rig = Rig.build(medium, spec)
    tester.send(can.Message(arbitration_id=0, data=b"\x01\x00", is_extended_id=False))
    medium.advance_to(MS)
    tester.send(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))
    medium.advance_to(2 * MS)
    frames = {f.arbitration_id: bytes(f.data) for f in tester.queue}
    q = FiveBar(spec.plant.geometry).inverse(PAPER_CENTER)
    k = 100 * 131072 / (2 * math.pi)
    for node, angle in zip((1, 2), q, strict=True):
        _, position, _ = struct.unpack("<Hih", frames[0x180 + node])
        assert position == round(angle * k)
    assert [d.state for d in rig.drives] == [State.SWITCH_ON_DISABLED] * 2
    rig.close()


def test_canopen_master_brings_up_both_drives_in_lockstep(medium: Medium) -> None:
    spec = RigSpec.from_config_mapping(config())
    rig = Rig.build(medium, spec)
    bus = VirtualBus(channel="rig-test", medium=medium)
    network = canopen.Network(bus)
    network.NOTIFIER_CYCLE = 0.05  # recv timeout of its thread: a quick disconnect
    network.connect()
    try:
        for node_id in (1, 2):
            node = network.add_node(node_id, str(DEFAULT_EDS))
            node.sdo.RESPONSE_TIMEOUT = 2.0
            assert node.sdo[0x1000].raw == 0x00020192
            node.sdo[0x6060].raw = 10
            for controlword in (0x06, 0x07, 0x0F):
                node.sdo[0x6040].raw = controlword
            assert node.sdo[0x6041].raw & 0x6F == 0x27
        # Only frame chains moved simulated time: bring-up took far less than a second.
        assert medium.now_ns() < 100 * MS
    finally:
        network.disconnect()
    assert [d.state for d in rig.drives] == [State.OPERATION_ENABLED] * 2


def test_torque_commands_move_the_plant(medium: Medium) -> None:
    spec = RigSpec.from_config_mapping(config())
    tester = Port(medium, name="tester")
    rig = Rig.build(medium, spec)
    q_start = [rig.plant.joint_position(i) for i in (0, 1)]

    def send(can_id: int, data: bytes) -> None:
        tester.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))

    send(0, b"\x01\x00")
    for node in (1, 2):
        send(0x600 + node, struct.pack("<BHBb3x", 0x2F, 0x6060, 0, 10))
    t = MS
    medium.advance_to(t)
    for k in range(300):
        controlword = 0x06 if k < 2 else 0x07 if k < 4 else 0x0F
        send(0x80, b"")
        medium.advance_to(t + 300_000)
        for node in (1, 2):
            send(0x200 + node, struct.pack("<Hh", controlword, 400))  # 400 ‰ ≈ 25.6 N·m
        t += MS
        medium.advance_to(t)
    assert [d.state for d in rig.drives] == [State.OPERATION_ENABLED] * 2
    moved = [rig.plant.joint_position(i) - q_start[i] for i in (0, 1)]
    assert all(m > 1e-3 for m in moved)  # 25.6 N·m beats the 10 N·m stiction
    rig.close()


def test_create_medium_carries_bus_faults() -> None:
    spec = RigSpec.from_config_mapping(
        config(bus_faults=[{"kind": "drop", "ids": [0x701], "probability": 1.0}])
    )
    medium = create_medium(spec, seed=1)
    sniffer = Port(medium, name="sniffer")
    Rig.build(medium, spec)
    medium.advance_to(MS)
    assert [f.arbitration_id for f in sniffer.queue] == [0x702]  # node 1's boot-up dropped
    medium.close()


# -- the drives command ---------------------------------------------------------------------------


def run_drives_command(config_file: Path, socket: Path) -> subprocess.CompletedProcess[str]:
    """``python -m virtual_bus drives --config FILE --socket PATH``, to its end."""
    return subprocess.run(
        [sys.executable, "-m", "virtual_bus", "drives", "--config", str(config_file),
         "--socket", str(socket)],
        capture_output=True, text=True, timeout=60, check=False,
    )


def test_drives_command_rejects_a_bad_file_in_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(config(drives=[{"efficiency": 2.0}])))
    result = run_drives_command(bad, tmp_path / "none.sock")
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        f"python -m virtual_bus drives: {bad}: rig.drives[0].efficiency: must be in (0, 1], got 2.0"
    ]


def test_drives_command_without_broker_exits_2(tmp_path: Path) -> None:
    good = tmp_path / "good.yaml"
    good.write_text(yaml.safe_dump(config()))
    result = run_drives_command(good, tmp_path / "none.sock")
    assert result.returncode == 2
    assert len(result.stderr.strip().splitlines()) == 1
    assert "cannot reach the broker" in result.stderr


def test_attach_bus_runs_the_rig_on_a_wall_clock_bus() -> None:
    spec = RigSpec.from_config_mapping(config(drives=[{"heartbeat_period": 0.01}]))
    drive_bus = VirtualBus(channel="rig-wall", clock="wall")
    master_bus = VirtualBus(channel="rig-wall", clock="wall")
    network = canopen.Network(master_bus)
    network.NOTIFIER_CYCLE = 0.05  # recv timeout of its thread: a quick disconnect
    network.connect()
    beats: list[bytes] = []
    network.subscribe(0x701, lambda _id, data, _ts: beats.append(bytes(data)))
    rig = Rig.attach_bus(drive_bus, spec)
    try:
        node = network.add_node(2, str(DEFAULT_EDS))
        node.sdo.RESPONSE_TIMEOUT = 2.0
        assert node.sdo[0x1000].raw == 0x00020192
        network.sync.transmit()
        deadline = time.monotonic() + 5.0  # wall clock: boot-up, heartbeats, the SYNC
        while (len(beats) < 3 or rig.plant.time_ns == 0) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert beats[0] == b"\x00" and beats[-1] == b"\x7f"
        # The SYNC advanced the plant on the rig's clock (0 at attachment, not the epoch).
        assert 0 < rig.plant.time_ns < 60 * 1_000_000_000
    finally:
        network.disconnect()
        rig.close()
        drive_bus.shutdown()
