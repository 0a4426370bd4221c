"""psmc_hil.config_ranges: every numeric key has a physical range, and hostile numbers in any
of them end in a one-line ConfigError or a valid Config, never a traceback."""

from __future__ import annotations

from copy import deepcopy
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from psmc_hil.config import load_config, parse_config
from psmc_hil.config_model import Config, to_plain
from psmc_hil.config_ranges import RANGES, numeric_leaves, range_key
from psmc_hil.errors import ConfigError
from virtual_bus.plant_params import PlantParams

REPO = Path(__file__).resolve().parent.parent
VIRTUAL = REPO / "configs" / "virtual.yaml"
EDS = str(REPO / "configs" / "drives" / "psmc-sim-drive.eds")


def full_mapping() -> dict[str, Any]:
    """configs/virtual.yaml resolved, with every optional numeric key of the rig, every
    scenario event kind and every bus fault kind written out."""
    mapping = load_config(VIRTUAL).to_mapping()
    mapping["loop"].update(priority=50, cpu=0)
    mapping["controller"]["limits"]["force_norm"] = 40.0
    plant = to_plain(PlantParams())
    plant["wall"] = {
        "point": [0.0, 0.1],
        "normal": [0.0, 1.0],
        "stiffness": 5e4,
        "damping": 100.0,
        "start": 8.5,
        "end": 9.0,
    }
    plant["external_force"] = {"start": 8.5, "end": 8.6, "force": [0.0, 1.0]}
    drive = {
        "node_id": 1,
        "counts_per_rev": 131072,
        "gear_ratio": 100,
        "sign": 1,
        "offset": 0.0,
        "rated_torque": 0.64,
        "efficiency": 1.0,
        "max_torque": 469,
        "sync_timeout": 0.02,
        "command_timeout": 0.02,
        "heartbeat_period": 0.1,
        "eds": EDS,
    }
    mapping["rig"] = {
        "drives": [drive],
        "plant": plant,
        "start": None,
        "faults": [
            {"kind": "encoder_glitch", "start": 8.7, "increments": 10, "joint": 0},
            {"kind": "overtemperature", "start": 8.8, "end": 8.9, "joint": 1},
        ],
        "bus_faults": [
            {"kind": "drop", "ids": [0x181], "probability": 0.5, "start": 8.0, "end": 8.1},
            {"kind": "delay", "id_range": [0x180, 0x1FF], "delay": 0.0002, "start": 8.0},
            {
                "kind": "babble",
                "id": 0x7F0,
                "rate": 2000.0,
                "data": [1, 2],
                "start": 8.0,
                "end": 8.01,
            },
        ],
    }
    mapping["scenario"]["events"] += [
        {"kind": "jump", "t": 7.5, "offset": [0.001, 0.0]},
        {
            "kind": "wall",
            "point": [0.0, 0.1],
            "normal": [0.0, 1.0],
            "stiffness": 5e4,
            "damping": 100.0,
            "start": 8.5,
            "end": 9.0,
        },
        {"kind": "force", "start": 8.5, "end": 8.6, "force": [0.0, 1.0]},
        {"kind": "silent", "start": 8.8, "end": 8.9, "joint": 1},
    ]
    return mapping


FULL = full_mapping()
LEAVES = [path for path, _ in numeric_leaves(FULL)]


def load(mapping: dict[str, Any]) -> Config:
    return parse_config(yaml.safe_dump(mapping, sort_keys=False), base_dir=REPO)


def with_value(mapping: dict[str, Any], path: str, value: Any) -> dict[str, Any]:
    """A deep copy of ``mapping`` with the leaf at ``path`` (``a.b[1].c``) set to ``value``."""
    copy = deepcopy(mapping)
    parts = path.replace("[", ".[").split(".")
    node: Any = copy
    for part in parts[:-1]:
        node = node[int(part[1:-1])] if part.startswith("[") else node[part]
    last = parts[-1]
    if last.startswith("["):
        node[int(last[1:-1])] = value
    else:
        node[last] = value
    return copy


def test_the_full_mapping_is_valid() -> None:
    assert isinstance(load(FULL), Config)


def test_every_numeric_key_has_a_range() -> None:
    assert sorted({range_key(path) for path in LEAVES} - set(RANGES)) == []


HOSTILE = (
    st.sampled_from(
        [10**400, -(10**400), 1e308, -1e308, 1e9, -1e9, 2**64, 0, -1, 5e-324, 1e-300, 0.5]
    )
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.integers()
)


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(path=st.sampled_from(LEAVES), value=HOSTILE)
def test_hostile_numbers_give_one_line_or_a_valid_config(path: str, value: Any) -> None:
    try:
        config = load(with_value(FULL, path, value))
    except ConfigError as exc:
        assert "\n" not in str(exc)
        assert str(exc).startswith("<string>")
    else:
        assert isinstance(config, Config)


@pytest.mark.parametrize(
    "path", [p for p in LEAVES if isinstance(dict(numeric_leaves(FULL))[p], float)]
)
def test_an_integer_of_400_digits_in_any_float_key_is_one_line(path: str) -> None:
    with pytest.raises(ConfigError) as info:
        load(with_value(FULL, path, 10**400))
    assert str(info.value).endswith("got an integer of about 10^400")


@pytest.mark.parametrize(
    ("path", "value", "expected"),
    [
        (
            "rig.bus_faults[2].rate",
            1e9,
            "must be in [0, 21276.6] frames/s (a CAN frame takes at "
            "least 47 bit times at 1 Mbit/s), got 1000000000.0",
        ),
        ("rig.bus_faults[2].rate", 1e308, "got 1e+308"),
        ("joints[0].torque_limit", 1e308, "must be in (0, 100000] N·m (at the output axis)"),
        ("joints[1].gear_ratio", 1e308, "must be in [0.001, 10000]"),
        ("drives.sdo_timeout", 1e308, "must be in (0, 60] s"),
        ("joints[0].offset", 1e308, "must be in [-100, 100] rad (about 16 turns)"),
        ("rig.plant.rotor_inertia", 1e308, "must be in [0, 1] kg·m² (at the motor shaft)"),
        ("log.queue_size", 10**12, "must be in [1, 1.67772e+07] entries"),
    ],
)
def test_named_hostile_values(path: str, value: Any, expected: str) -> None:
    with pytest.raises(ConfigError) as info:
        load(with_value(FULL, path, value))
    assert f": {path}: " in str(info.value)
    assert expected in str(info.value)


def test_a_babbling_node_at_the_highest_rate_runs(tmp_path: Path) -> None:
    """The bound is one a run survives (10⁹ frames/s crashed the compiled medium): a bus
    this full ends in the safe stop of a missed-SYNC streak, or the run completes."""
    from psmc_hil.cli import main

    top = RANGES["rig.bus_faults[].rate"].high
    (tmp_path / "x.yaml").write_text(
        f"base: {VIRTUAL}\nscenario: {{duration: 0.3, t0: -1.0, events: []}}\n"
        f"rig:\n  bus_faults:\n    - {{kind: babble, id: 0x7F0, rate: {top!r}, start: 0.0}}\n"
        f"log: {{path: {tmp_path / 'x.mcap'}}}\n"
    )
    assert main(["run", "--config", str(tmp_path / "x.yaml")]) in (0, 3)
    assert (tmp_path / "x.mcap").stat().st_size > 0


def test_the_rig_alone_applies_the_ranges_too() -> None:
    """``virtual_bus serve --drives FILE`` reads the rig without the gateway's loader."""
    from virtual_bus.errors import SpecError
    from virtual_bus.spec import RigSpec

    hostile = with_value(FULL, "rig.plant.rotor_inertia", 10**400)
    with pytest.raises(SpecError) as info:
        RigSpec.from_config_mapping(hostile)
    assert str(info.value) == (
        "rig.plant.rotor_inertia: must be in [0, 1] kg·m² (at the motor shaft), "
        "got an integer of about 10^400"
    )


def test_command_line_overrides_are_bounded_too(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from psmc_hil.cli import main

    assert main(["run", "--config", str(VIRTUAL), "--duration", "1e308"]) == 2
    assert capsys.readouterr().err.endswith(
        "(with overrides): scenario.duration: must be in (0, 1e+06] s (11.5 days), got 1e+308\n"
    )
