"""psmc_hil.config: YAML → validated frozen dataclasses, one-line ConfigErrors."""

from __future__ import annotations

import dataclasses
import inspect
import os
import sys
from datetime import UTC, datetime
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from psmc_hil import kinematics
from psmc_hil.config import load_config, parse_config
from psmc_hil.config_model import (
    Config,
    FigureEightConfig,
    HardwareEvent,
    HoldConfig,
    JumpEvent,
    StepConfig,
)
from psmc_hil.errors import ConfigError

REPO = Path(__file__).resolve().parent.parent
DATA = Path(__file__).resolve().parent / "data" / "config"
MINIMAL = (DATA / "minimal.yaml").read_text()
SHIPPED = sorted(
    [
        REPO / "configs" / "virtual.yaml",
        REPO / "configs" / "virtual-realtime.yaml",
        REPO / "configs" / "robot-example.yaml",
        *(REPO / "configs" / "paper").glob("*.yaml"),
    ]
)


@pytest.fixture
def in_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Work in tmp_path so files are named x.yaml in messages."""
    monkeypatch.chdir(tmp_path)
    return tmp_path


def variant(old: str, new: str, text: str = MINIMAL) -> str:
    """MINIMAL with one exact line replaced (``new`` may hold several lines, or none)."""
    lines = text.splitlines()
    assert lines.count(old) >= 1, old
    index = lines.index(old)
    return "\n".join(lines[:index] + ([new] if new else []) + lines[index + 1 :]) + "\n"


def error_of(text: str, name: str = "x.yaml") -> str:
    Path(name).write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(name)
    message = str(info.value)
    assert "\n" not in message
    return message


# --------------------------------------------------------------------------- valid files


def test_minimal_file_takes_every_default(in_tmp: Path) -> None:
    Path("x.yaml").write_text(MINIMAL)
    config = load_config("x.yaml")
    assert config.bus.bitrate == 1_000_000
    assert config.loop.period == 0.001
    assert config.loop.sync == "gateway"
    assert config.loop.priority is None
    assert config.robot.geometry == kinematics.PAPER_FIVE_BAR
    assert config.joints[0].offset == 0.0 and config.joints[0].sign == 1
    assert config.joints[1].efficiency == 1.0
    assert config.joints[0].gear_ratio == 100.0 and isinstance(config.joints[0].gear_ratio, float)
    assert config.controller.limits.force_norm is None
    assert config.controller.limits.joint_torque is True
    assert config.trajectory == FigureEightConfig(
        Ax=0.25, Ay=0.15, Lambda=6.0, center=kinematics.PAPER_CENTER
    )
    assert config.scenario.duration == 9.0 and config.scenario.t0 == -1.0
    assert config.scenario.events == ()
    assert config.drives.eds is None and config.drives.on_fault == "safe_stop"
    assert config.watchdogs.max_motor_speed == 650.0
    assert config.log.path == str(in_tmp / "runs" / "{name}-{time}.mcap")
    assert config.rig is None and not config.is_virtual
    assert config.source_path == Path("x.yaml")


def test_config_is_frozen(in_tmp: Path) -> None:
    Path("x.yaml").write_text(MINIMAL)
    config = load_config("x.yaml")
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.controller.K = 1.0  # type: ignore[misc]


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_configs_validate_and_round_trip(path: Path, tmp_path: Path) -> None:
    config = load_config(path)
    resolved = config.resolved_yaml()
    again = parse_config(resolved, source_name=path.name, base_dir=tmp_path)
    assert again == config
    assert again.resolved_yaml() == resolved
    copy = tmp_path / path.name
    copy.write_text(resolved)
    assert load_config(copy) == config


def test_virtual_config_is_the_papers_experiment() -> None:
    config = load_config(REPO / "configs" / "virtual.yaml")
    assert config.is_virtual
    assert config.robot.kinematics == "five_bar"
    assert config.robot.geometry == kinematics.PAPER_FIVE_BAR
    assert [j.node_id for j in config.joints] == [1, 2]
    assert {(j.counts_per_rev, j.gear_ratio, j.torque_limit) for j in config.joints} == {
        (131072, 100.0, 30.0)
    }
    c = config.controller
    assert (c.K, c.B, c.L, c.H) == (80000.0, 300.0, 100000.0, 0.2)
    assert c.limits.force_norm is None and c.limits.joint_torque
    assert config.trajectory == FigureEightConfig(
        Ax=0.25, Ay=0.15, Lambda=6.0, center=kinematics.PAPER_CENTER
    )
    assert config.scenario.power_cuts == ((1.8, 4.2),)
    # The run starts at rest before the figure-eight (−Λ/8) and covers the rest after 7 s.
    assert config.scenario.t0 < -6.0 / 8
    assert config.scenario.t0 + config.scenario.duration > 7.0
    assert config.drives.eds == REPO / "configs" / "drives" / "psmc-sim-drive.eds"


TABLE_I = {
    "A": (0.0, 80000.0, 300.0, 0.00375),
    "B": (0.0, 80000.0, 16000.0, 0.2),
    "C": (0.0, 80000.0, 300.0, 0.2),
    "D": (100000.0, 80000.0, 300.0, 0.2),
}


@pytest.mark.parametrize("setting", sorted(TABLE_I))
def test_paper_settings_differ_from_the_virtual_rig_only_in_the_controller(setting: str) -> None:
    virtual = load_config(REPO / "configs" / "virtual.yaml").to_mapping()
    config = load_config(REPO / "configs" / "paper" / f"{setting}.yaml")
    c = config.controller
    assert TABLE_I[setting] == (c.L, c.K, c.B, c.H)
    assert c.limits.force_norm == 40.0 and c.limits.joint_torque
    mapping = config.to_mapping()
    del mapping["controller"], virtual["controller"]
    assert mapping == virtual
    started = datetime(2026, 1, 2, 3, 4, 5, tzinfo=UTC)
    # log.path left out: runs/ under the current directory, named after the file given.
    assert config.output_path(started) == Path.cwd() / "runs" / f"{setting}-20260102T030405Z.mcap"


# --------------------------------------------------------------------------- error kinds


@pytest.mark.parametrize(
    ("old", "new", "expected"),
    [
        pytest.param(
            "  K: 80000.0",
            "  KK: 80000.0",
            "x.yaml:18: controller.KK: unknown key (did you mean 'K'?); "
            "allowed: B, H, K, L, limits",
            id="unknown-key",
        ),
        pytest.param(
            "controller:",
            "contoller:",
            "x.yaml:17: contoller: unknown key (did you mean 'controller'?); allowed: "
            "base, bus, controller, drives, joints, log, loop, rig, robot, scenario, "
            "trajectory, watchdogs",
            id="unknown-section",
        ),
        pytest.param(
            "    gear_ratio: 100",
            "    gear_ratio: 100\n    colour: red",
            "x.yaml:11: joints[0].colour: unknown key; allowed: counts_per_rev, "
            "efficiency, gear_ratio, name, node_id, offset, sign, torque_limit",
            id="unknown-key-in-list-entry",
        ),
        pytest.param(
            "  K: 80000.0",
            "  K: true",
            "x.yaml:18: controller.K: must be a number, got the boolean true",
            id="bool-is-not-a-number",
        ),
        pytest.param(
            "  K: 80000.0",
            "  K: fast",
            "x.yaml:18: controller.K: must be a number, got the string 'fast'",
            id="string-is-not-a-number",
        ),
        pytest.param(
            "  K: 80000.0",
            "  K: 8e4",
            "x.yaml:18: controller.K: must be a number, got the string '8e4' (YAML reads an "
            "exponent without a decimal point as text: write e.g. 1.0e-6)",
            id="yaml-exponent-is-text",
        ),
        pytest.param(
            "  K: 80000.0",
            "  K: .nan",
            "x.yaml:18: controller.K: must be finite, got nan",
            id="nan",
        ),
        pytest.param(
            "    counts_per_rev: 131072",
            "    counts_per_rev: 131072.0",
            "x.yaml:9: joints[0].counts_per_rev: must be an integer, got 131072.0",
            id="float-is-not-an-int",
        ),
        pytest.param(
            "  channel: can0",
            "  channel: 0",
            "x.yaml:3: bus.channel: must be a non-empty string, got 0",
            id="int-is-not-a-string",
        ),
        pytest.param(
            "  K: 80000.0",
            "  K: -5",
            "x.yaml:18: controller.K: must be > 0, got -5",
            id="out-of-range",
        ),
        pytest.param(
            "    node_id: 2",
            "    node_id: 128",
            "x.yaml:13: joints[1].node_id: must be in [1, 127], got 128",
            id="node-id-range",
        ),
        pytest.param(
            "    gear_ratio: 100",
            "    gear_ratio: 100\n    sign: 2",
            "x.yaml:11: joints[0].sign: must be 1 or -1, got 2",
            id="sign",
        ),
        pytest.param(
            "    gear_ratio: 100",
            "    gear_ratio: 100\n    efficiency: 1.5",
            "x.yaml:11: joints[0].efficiency: must be in (0, 1], got 1.5",
            id="efficiency",
        ),
        pytest.param(
            "  channel: can0", "", "x.yaml:1: bus.channel: missing required key", id="missing-key"
        ),
        pytest.param(
            "    torque_limit: 30.0",
            "",
            "x.yaml:7: joints[0].torque_limit: missing required key",
            id="missing-key-in-list-entry",
        ),
        pytest.param(
            "    node_id: 2",
            "    node_id: 1",
            "x.yaml:13: joints[1].node_id: duplicate node id 1 (also joints[0])",
            id="duplicate-node-id",
        ),
        pytest.param(
            "  - name: right",
            "  - name: left",
            "x.yaml:12: joints[1].name: duplicate joint name 'left' (also joints[0])",
            id="duplicate-joint-name",
        ),
        pytest.param(
            "  B: 300.0",
            "  K: 1.0",
            "x.yaml:19: controller.K: duplicate key (first written on line 18)",
            id="duplicate-yaml-key",
        ),
        pytest.param(
            "  kinematics: five_bar",
            "  kinematics: five_bars",
            "x.yaml:5: robot.kinematics: must be one of five_bar | serial_2link, got "
            "the string 'five_bars' (did you mean 'five_bar'?)",
            id="choice",
        ),
        pytest.param(
            "  kind: figure_eight",
            "  kind: figure_eight\n  point: [0, 0.4]",
            "x.yaml:24: trajectory.point: not a parameter of kind figure_eight; "
            "allowed: Ax, Ay, Lambda, center, kind",
            id="key-of-another-kind",
        ),
        pytest.param(
            "  kind: figure_eight",
            "  kind: hold\n  point: [0, 0.4, 1]",
            "x.yaml:24: trajectory.point: must be a list [x, y] of two numbers, got a list of 3",
            id="point-length",
        ),
        pytest.param(
            "  kind: figure_eight",
            "  kind: step\n  before: [0, 0.4]\n  after: [0, yes]\n  t_step: 1",
            "x.yaml:25: trajectory.after[1]: must be a number, got the boolean true",
            id="point-element",
        ),
        pytest.param(
            "  H: 0.2",
            "  H: 0.2\n  limits: {force_norm: 0}",
            "x.yaml:22: controller.limits.force_norm: must be > 0, got 0",
            id="nested-mapping",
        ),
        pytest.param(
            "  K: 80000.0",
            "  K: [80000",
            "x.yaml:19: not valid YAML: while parsing a flow sequence, expected ',' or ']', "
            "but got ':'",
            id="not-yaml-inline",
        ),
    ],
)
def test_each_error_kind_is_one_located_line(
    in_tmp: Path, old: str, new: str, expected: str
) -> None:
    assert error_of(variant(old, new)) == expected


def test_missing_section_has_no_line(in_tmp: Path) -> None:
    text = MINIMAL.replace("trajectory:\n  kind: figure_eight\n", "")
    assert error_of(text) == "x.yaml: trajectory: missing required section"


def test_joint_count_must_match_the_kinematics(in_tmp: Path) -> None:
    third = "  - {name: third, node_id: 3, counts_per_rev: 1, gear_ratio: 1, torque_limit: 1}"
    text = variant("controller:", third + "\ncontroller:")
    assert error_of(text) == "x.yaml:6: joints: the kinematics has 2 actuated joints, got 3 entries"


@pytest.mark.parametrize(
    ("name", "expected"),
    [
        (
            "not-yaml.yaml",
            "not-yaml.yaml:2: not valid YAML: while parsing a flow sequence, expected ',' or ']', "
            "but got ':'",
        ),
        ("top-list.yaml", "top-list.yaml: the top level must be a mapping, got a list of 2"),
        ("empty.yaml", "empty.yaml: the file is empty (expected a mapping of sections)"),
        (
            "comments-only.yaml",
            "comments-only.yaml: the file is empty (expected a mapping of sections)",
        ),
        ("not-utf8.yaml", "not-utf8.yaml: not UTF-8 text (byte 0)"),
        ("absent.yaml", "absent.yaml: cannot read the file: No such file or directory"),
        (".", ".: cannot read the file: not a regular file (a directory)"),
    ],
)
def test_file_level_errors(monkeypatch: pytest.MonkeyPatch, name: str, expected: str) -> None:
    monkeypatch.chdir(DATA)
    with pytest.raises(ConfigError) as info:
        load_config(name)
    assert str(info.value) == expected


def test_several_documents_are_not_one_config(in_tmp: Path) -> None:
    assert error_of(MINIMAL + "---\nbus: {}\n").startswith(
        "x.yaml:24: not valid YAML: expected a single document in the stream, but found another"
    )


def test_unsafe_tag_is_rejected(in_tmp: Path) -> None:
    text = variant("  K: 80000.0", "  K: !!python/object:os.system 1")
    assert error_of(text).startswith("x.yaml:18: controller.K: not valid YAML: could not determine")


def test_message_names_the_file_as_given(tmp_path: Path) -> None:
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "x.yaml").write_text(variant("  K: 80000.0", "  K: -5"))
    with pytest.raises(ConfigError) as info:
        load_config(tmp_path / "sub" / ".." / "sub" / "x.yaml")
    assert str(info.value) == f"{tmp_path}/sub/x.yaml:18: controller.K: must be > 0, got -5"


# --------------------------------------------------------------------------- cross-section


def test_feedback_deadline_inside_the_period(in_tmp: Path) -> None:
    text = MINIMAL + "loop:\n  period: 0.001\n  feedback_deadline: 0.001\n"
    assert error_of(text) == ("x.yaml:26: loop.feedback_deadline: must be in (0, 0.001), got 0.001")


def test_heartbeat_timeout_exceeds_its_period(in_tmp: Path) -> None:
    text = MINIMAL + "drives:\n  heartbeat_period: 0.1\n  heartbeat_timeout: 0.1\n"
    assert error_of(text) == "x.yaml:26: drives.heartbeat_timeout: must be > 0.1, got 0.1"


def test_heartbeat_whole_milliseconds(in_tmp: Path) -> None:
    text = MINIMAL + "drives:\n  heartbeat_period: 0.0505\n"
    assert error_of(text).startswith(
        "x.yaml:25: drives.heartbeat_period: must be a whole number of milliseconds"
    )


def test_period_must_fit_0x60c2(in_tmp: Path) -> None:
    text = MINIMAL + "loop:\n  period: 0.0012345\n  feedback_deadline: 0.0005\n"
    assert error_of(text) == (
        "x.yaml:25: loop.period: 0.0012345 s cannot be written to 0x60C2 (1..255 x 10^-3..10^-6 s)"
    )


def test_bus_load_above_the_ceiling(in_tmp: Path) -> None:
    text = variant("  channel: can0", "  channel: can0\n  bitrate: 250000")
    message = error_of(text)
    assert message.startswith("x.yaml: drives.bus_load_ceiling: worst-case bus load 2")
    assert "above the ceiling 80%" in message


def test_hardware_events_need_the_virtual_rig(in_tmp: Path) -> None:
    text = MINIMAL + "scenario:\n  events:\n    - {kind: power_cut, start: 1.8, end: 4.2}\n"
    assert error_of(text) == (
        "x.yaml:26: scenario.events[0].kind: power_cut events need the virtual rig "
        "(bus.interface: virtual_bus on an in-process channel, or --virtual)"
    )


def test_jump_events_are_validated_here(in_tmp: Path) -> None:
    good = MINIMAL + "scenario:\n  events:\n    - {kind: jump, t: 3.0, offset: [0.02, 0.0]}\n"
    Path("x.yaml").write_text(good)
    config = load_config("x.yaml")
    assert config.scenario.events == (JumpEvent(t=3.0, offset=(0.02, 0.0)),)
    assert config.scenario.jumps == config.scenario.events
    bad = good.replace("offset: [0.02, 0.0]", "offset: 0.02")
    assert error_of(bad) == (
        "x.yaml:26: scenario.events[0].offset: must be a list [x, y] of two numbers, got 0.02"
    )
    unknown = good.replace("kind: jump", "kind: jmup")
    assert error_of(unknown).startswith(
        "x.yaml:26: scenario.events[0].kind: must be one of jump | power_cut"
    )
    extra = good.replace("t: 3.0", "t: 3.0, at: 1")
    assert error_of(extra).startswith("x.yaml:26: scenario.events[0].at: unknown key")


def test_log_path_placeholders(in_tmp: Path) -> None:
    text = MINIMAL + "log:\n  path: out/{name}-{date}.mcap\n"
    assert error_of(text) == (
        "x.yaml:25: log.path: unknown placeholder {date}; allowed: {time}, {name}"
    )
    assert error_of(MINIMAL + "log:\n  flush_interval: 0.6\n") == (
        "x.yaml:25: log.flush_interval: must be in (0, 0.5], got 0.6"
    )


def test_relative_paths_resolve_against_the_config_file(tmp_path: Path) -> None:
    (tmp_path / "conf").mkdir()
    (tmp_path / "conf" / "drive.eds").write_bytes(
        (REPO / "configs" / "drives" / "psmc-sim-drive.eds").read_bytes()
    )
    (tmp_path / "conf" / "x.yaml").write_text(
        MINIMAL + "drives:\n  eds: drive.eds\nlog:\n  path: ../runs/{name}-{time}.mcap\n"
    )
    config = load_config(tmp_path / "conf" / "x.yaml")
    assert config.drives.eds == tmp_path / "conf" / "drive.eds"
    stamp = datetime(2026, 5, 6, 7, 8, 9, tzinfo=UTC)
    assert config.output_path(stamp) == tmp_path / "runs" / "x-20260506T070809Z.mcap"


def test_missing_eds_file(in_tmp: Path) -> None:
    text = MINIMAL + "drives:\n  eds: nowhere.eds\n"
    assert error_of(text) == "x.yaml:25: drives.eds: no such file: nowhere.eds"
    Path("x.yaml").write_text(text)
    assert load_config("x.yaml", check_files=False).drives.eds == in_tmp / "nowhere.eds"


DISTAL = [kinematics.PAPER_FIVE_BAR.distal[0] + 0.01, kinematics.PAPER_FIVE_BAR.distal[1]]


def test_robot_geometry_fields_follow_the_kinematics(in_tmp: Path) -> None:
    text = variant(
        "  kinematics: five_bar", f"  kinematics: five_bar\n  five_bar:\n    distal: {DISTAL}"
    )
    Path("x.yaml").write_text(text)
    geometry = load_config("x.yaml").robot.geometry
    assert geometry == dataclasses.replace(kinematics.PAPER_FIVE_BAR, distal=(DISTAL[0], DISTAL[1]))
    too_wide = text.replace(f"distal: {DISTAL}", "base_separation: 50.0")
    assert error_of(too_wide).startswith(
        "x.yaml:6: robot.five_bar: base_separation 50.0 m is too large"
    )
    typo = text.replace("distal:", "distl:")
    assert error_of(typo).startswith(
        "x.yaml:7: robot.five_bar.distl: unknown key (did you mean 'distal'?)"
    )
    other = text.replace("five_bar:\n", "serial_2link:\n", 1)
    assert error_of(other) == (
        "x.yaml:6: robot.serial_2link: geometry of serial_2link, but robot.kinematics is five_bar"
    )


def test_serial_2link(in_tmp: Path) -> None:
    text = variant(
        "  kinematics: five_bar", "  kinematics: serial_2link\n  serial_2link: {l1: 0.4, l2: 0.3}"
    )
    text = variant("  kind: figure_eight", "  kind: hold\n  point: [0.3, 0.3]", text)
    Path("x.yaml").write_text(text)
    config = load_config("x.yaml")
    arm = config.robot.build()
    assert isinstance(arm, kinematics.Serial2Link)
    assert (arm.l1, arm.l2, arm.elbow) == (0.4, 0.3, "up")
    assert config.trajectory == HoldConfig(point=(0.3, 0.3))
    missing = text.replace("l2: 0.3", "elbow: down")
    assert error_of(missing) == "x.yaml:6: robot.serial_2link.l2: missing required key"


def test_step_trajectory(in_tmp: Path) -> None:
    text = variant(
        "  kind: figure_eight",
        "  kind: step\n  before: [0, 0.4]\n  after: [0.05, 0.4]\n  t_step: 1",
    )
    Path("x.yaml").write_text(text)
    assert load_config("x.yaml").trajectory == StepConfig(
        before=(0.0, 0.4), after=(0.05, 0.4), t_step=1.0
    )


def test_bus_options_are_python_can_kwargs(in_tmp: Path) -> None:
    text = variant("  channel: can0", "  channel: can0\n  options: {receive_own_messages: false}")
    Path("x.yaml").write_text(text)
    assert dict(load_config("x.yaml").bus.options) == {"receive_own_messages": False}
    clash = text.replace("receive_own_messages: false", "bitrate: 5")
    assert error_of(clash) == "x.yaml:4: bus.options.bitrate: set bus.bitrate instead"
    nested = text.replace("false}", "[1, 2]}")
    assert error_of(nested) == (
        "x.yaml:4: bus.options.receive_own_messages: must be a scalar, got a list of 2"
    )


# --------------------------------------------------------------------------- base


def test_base_merges_mappings_and_keeps_provenance(tmp_path: Path) -> None:
    (tmp_path / "common").mkdir()
    (tmp_path / "common" / "base.yaml").write_text(MINIMAL + "log:\n  path: runs/{name}.mcap\n")
    (tmp_path / "run.yaml").write_text(
        "base: common/base.yaml\ncontroller:\n  L: 100000.0\njoints:\n"
        "  - {name: a, node_id: 5, counts_per_rev: 4096, gear_ratio: 50, torque_limit: 10}\n"
        "  - {name: b, node_id: 6, counts_per_rev: 4096, gear_ratio: 50, torque_limit: -1}\n"
    )
    with pytest.raises(ConfigError) as info:
        load_config(tmp_path / "run.yaml")
    # The overlay's list replaced the base's: its error is located in run.yaml.
    assert str(info.value) == f"{tmp_path}/run.yaml:6: joints[1].torque_limit: must be > 0, got -1"
    (tmp_path / "run.yaml").write_text(
        (tmp_path / "run.yaml").read_text().replace("torque_limit: -1", "torque_limit: 10")
    )
    config = load_config(tmp_path / "run.yaml")
    assert (config.controller.K, config.controller.L) == (80000.0, 100000.0)
    assert [j.node_id for j in config.joints] == [5, 6]
    # log.path was written in common/base.yaml: relative to that file; {name} is run.yaml's.
    assert config.output_path(datetime.now(UTC)) == tmp_path / "common" / "runs" / "run.mcap"
    assert "base" not in config.to_mapping()


def test_errors_inside_the_base_name_the_base(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(DATA.parent)
    with pytest.raises(ConfigError) as info:
        load_config("config/uses-base-bad.yaml")
    assert str(info.value) == "config/base-bad.yaml:19: controller.K: must be > 0, got -5"


def test_base_cycle_and_missing_base(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.chdir(DATA)
    with pytest.raises(ConfigError) as info:
        load_config("base-cycle-a.yaml")
    assert str(info.value) == (
        "base-cycle-b.yaml:1: base: circular base: 'base-cycle-a.yaml' is already being loaded"
    )
    monkeypatch.chdir(tmp_path)
    Path("x.yaml").write_text("base: gone.yaml\n")
    with pytest.raises(ConfigError) as info:
        load_config("x.yaml")
    assert str(info.value) == "x.yaml:1: base: no such file: gone.yaml"


# --------------------------------------------------------------------------- API


def test_with_overrides_applies_and_validates(in_tmp: Path) -> None:
    Path("x.yaml").write_text(MINIMAL)
    config = load_config("x.yaml")
    changed = config.with_overrides(duration=2.5, seed=7, log_path=Path("out/run.mcap"))
    assert changed.scenario.duration == 2.5 and changed.scenario.seed == 7
    assert changed.log.path == str(in_tmp / "out" / "run.mcap")
    assert dataclasses.replace(changed, scenario=config.scenario, log=config.log) == config
    with pytest.raises(ConfigError) as info:
        config.with_overrides(duration=-1.0)
    assert str(info.value) == "x.yaml (with overrides): scenario.duration: must be > 0, got -1.0"


def test_load_for_the_virtual_rig_switches_the_bus(in_tmp: Path) -> None:
    text = variant("  channel: can0", "  channel: can0\n  options: {receive_own_messages: false}")
    text += "scenario:\n  events:\n    - {kind: power_cut, start: 1.8, end: 4.2}\n"
    Path("x.yaml").write_text(text)
    # On its own bus, the rig's events are refused; on the virtual rig, they are the point.
    with pytest.raises(ConfigError, match="power_cut events need the virtual rig"):
        load_config("x.yaml")
    virtual = load_config("x.yaml", virtual=True)
    assert virtual.is_virtual and virtual.rig is not None
    assert virtual.bus.channel == "can0" and dict(virtual.bus.options) == {}
    assert virtual.scenario.power_cuts == ((1.8, 4.2),)
    assert virtual.to_mapping()["bus"]["interface"] == "virtual_bus"
    assert parse_config(virtual.resolved_yaml()) == virtual


def test_rig_section_alone_does_not_make_a_run_virtual(in_tmp: Path) -> None:
    Path("x.yaml").write_text(MINIMAL + "rig:\n  plant: {tip_mass: 0.6}\n")
    config = load_config("x.yaml")
    assert not config.is_virtual
    assert config.rig is not None and config.rig.plant.tip_mass == 0.6
    assert error_of(MINIMAL + "rig:\n  plant: {tip_mass: -1}\n").startswith(
        "x.yaml:25: rig.plant.tip_mass: "
    )


def test_parse_config_names_the_source(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as info:
        parse_config(variant("  K: 80000.0", "  K: 0"), source_name="run.mcap#config")
    assert str(info.value) == "run.mcap#config:18: controller.K: must be > 0, got 0"
    config = parse_config(
        MINIMAL + "log:\n  path: logs/{name}.mcap\n", source_name="m.yaml", base_dir=tmp_path
    )
    assert config.output_path(datetime.now(UTC)) == tmp_path / "logs" / "m.mcap"


def test_hardware_event_window(tmp_path: Path) -> None:
    text = variant("  interface: socketcan", "  interface: virtual_bus")
    text += "scenario:\n  events:\n    - {kind: power_cut, start: 1.8, end: 4.2, mode: voltage}\n"
    config = parse_config(text, base_dir=tmp_path)
    (event,) = config.scenario.events
    assert isinstance(event, HardwareEvent)
    assert event.window == (1.8, 4.2) and event.fields["mode"] == "voltage"


def test_trajectory_and_robot_build(in_tmp: Path) -> None:
    Path("x.yaml").write_text(MINIMAL)
    config = load_config("x.yaml")
    arm = config.robot.build()
    assert isinstance(arm, kinematics.FiveBar)
    figure = config.trajectory.build()
    assert figure.position(-10.0) == pytest.approx(
        (kinematics.PAPER_CENTER[0] - 0.125, kinematics.PAPER_CENTER[1] - 0.15)
    )


# --------------------------------------------------------------------------- robustness

_VALUES = st.sampled_from(
    [
        "true",
        "-1",
        "0",
        "1e400",
        ".nan",
        "x",
        "[1, 2]",
        "{}",
        "null",
        "''",
        "[",
        "{a: 1}",
        "2.5",
        "- 1",
        "&a 1",
        "*a",
        "!!binary aGk=",
        "<<: {}",
    ]
)


@settings(
    max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.data())
def test_only_config_errors_escape(in_tmp: Path, data: st.DataObject) -> None:
    """Any mutation of a valid file either loads or raises ConfigError (one line)."""
    lines = MINIMAL.splitlines()
    for _ in range(data.draw(st.integers(1, 3))):
        index = data.draw(st.integers(0, len(lines) - 1))
        action = data.draw(st.sampled_from(["delete", "value", "key", "indent"]))
        line = lines[index]
        if action == "delete":
            del lines[index]
        elif action == "value" and ":" in line:
            lines[index] = line.split(":")[0] + ": " + data.draw(_VALUES)
        elif action == "key" and ":" in line:
            lines[index] = line.replace(line.strip().split(":")[0], data.draw(_VALUES), 1)
        else:
            lines[index] = " " + line
        if not lines:
            break
    try:
        config = parse_config("\n".join(lines) + "\n", base_dir=in_tmp)
    except ConfigError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("<string>")
    else:
        assert isinstance(config, Config)


def test_no_stray_files_written(in_tmp: Path) -> None:
    Path("x.yaml").write_text(MINIMAL)
    load_config("x.yaml").resolved_yaml()
    assert sorted(os.listdir(in_tmp)) == ["x.yaml"]


# --------------------------------------------------------------------------- rig

VIRTUAL_MINIMAL = variant("  interface: socketcan", "  interface: virtual_bus")


@pytest.mark.parametrize(
    ("extra", "expected"),
    [
        ("rig:\n  drives:\n    - {efficiency: 2}\n", "x.yaml:26: rig.drives[0].efficiency: "),
        ("rig:\n  plnt: {}\n", "x.yaml:25: rig.plnt: unknown key"),
        ("rig:\n  plant: {gear_ratio: -1}\n", "x.yaml:25: rig.plant.gear_ratio: "),
        (
            "scenario:\n  events:\n    - kind: power_cut\n      start: 4.8\n      end: 4.2\n",
            "x.yaml:28: scenario.events[0].end: ",
        ),
        (
            "scenario:\n  events:\n    - {kind: power_cut, start: 1.8, end: 4.2, mode: bogus}\n",
            "x.yaml:26: scenario.events[0].mode: ",
        ),
    ],
    ids=["drive-override", "unknown-rig-key", "plant", "event-window", "event-mode"],
)
def test_rig_spec_errors_are_located(in_tmp: Path, extra: str, expected: str) -> None:
    assert error_of(VIRTUAL_MINIMAL + extra).startswith(expected)


def test_rig_spec_is_built_for_a_virtual_bus(in_tmp: Path) -> None:
    from virtual_bus.spec import RigSpec

    Path("x.yaml").write_text(VIRTUAL_MINIMAL)
    config = load_config("x.yaml")
    assert isinstance(config.rig, RigSpec)
    assert [d.node_id for d in config.rig.drives] == [1, 2]
    assert config.rig_section is None and "rig" not in config.to_mapping()
    # The drives' defaults come from joints: what the host believes.
    assert [d.torque_limit for d in config.rig.drives] == [30.0, 30.0]


def test_rig_drive_eds_is_resolved_against_the_config(tmp_path: Path) -> None:
    (tmp_path / "conf").mkdir()
    eds = REPO / "configs" / "drives" / "psmc-sim-drive.eds"
    (tmp_path / "conf" / "sim.eds").write_bytes(eds.read_bytes())
    (tmp_path / "conf" / "x.yaml").write_text(
        VIRTUAL_MINIMAL + "rig:\n  drives:\n    - {eds: sim.eds}\n"
    )
    config = load_config(tmp_path / "conf" / "x.yaml")
    assert config.rig.drives[0].eds == tmp_path / "conf" / "sim.eds"
    resolved = config.to_mapping()["rig"]["drives"][0]["eds"]
    assert resolved == str(tmp_path / "conf" / "sim.eds")
    assert parse_config(config.resolved_yaml(), base_dir=REPO) == config


# --------------------------------------------------------------------------- workspace


def test_reference_outside_the_workspace(in_tmp: Path) -> None:
    far = variant("  kind: figure_eight", "  kind: hold\n  point: [0.0, 20.0]")
    assert error_of(far).startswith(
        "x.yaml:22: trajectory: the reference leaves the five_bar workspace at t = -1.000 s, "
        "p = (0.0000, 20.0000) m: unreachable ("
    )
    wide = variant("  kind: figure_eight", "  kind: figure_eight\n  Ax: 20.0")
    assert error_of(wide).startswith("x.yaml:22: trajectory: the reference leaves the five_bar")


def test_jump_outside_the_workspace_names_the_jump(in_tmp: Path) -> None:
    text = MINIMAL + (
        "scenario:\n  events:\n    - {kind: jump, t: 0.5, offset: [0.01, 0.0]}\n"
        "    - {kind: jump, t: 2.0, offset: [0.0, 15.0]}\n"
    )
    assert error_of(text).startswith(
        "x.yaml:27: scenario.events[1]: the reference leaves the five_bar workspace at t = 2.000 s"
    )


def test_reference_too_close_to_a_singularity(in_tmp: Path) -> None:
    text = MINIMAL + "watchdogs:\n  singularity_min: 0.99\n"
    message = error_of(text)
    assert message.startswith("x.yaml:22: trajectory: the reference leaves the five_bar")
    assert "< watchdogs.singularity_min 0.99" in message


def test_every_key_is_documented() -> None:
    import psmc_hil.config_model as module

    docs = (REPO / "docs" / "configuration.md").read_text()
    sections = [
        module.BusConfig,
        module.LoopConfig,
        module.JointConfig,
        module.LimitsConfig,
        module.ControllerConfig,
        module.FigureEightConfig,
        module.HoldConfig,
        module.StepConfig,
        module.ScenarioConfig,
        module.DrivesConfig,
        module.WatchdogsConfig,
        module.LogConfig,
    ]
    names = {f.name for cls in sections for f in dataclasses.fields(cls)}
    names |= {f.name for f in dataclasses.fields(kinematics.PAPER_FIVE_BAR)}
    names |= {"kinematics", "five_bar", "serial_2link", "l1", "l2", "elbow", "kind", "base"}
    missing = sorted(
        n
        for n in names
        if f"`{n}`" not in docs
        and f"`limits.{n}`" not in docs
        and f"`five_bar.{n}`" not in docs
        and f"`serial_2link.{n}`" not in docs
    )
    assert missing == []


_finite = st.floats(min_value=1e-6, max_value=1e6, allow_nan=False, allow_infinity=False)


@settings(max_examples=25, deadline=None)
@given(
    gains=st.tuples(_finite, _finite, _finite, st.floats(1e-6, 100.0)),
    offset=st.floats(-10, 10),
    force=st.none() | st.floats(1e-6, 1e5),
    seed=st.integers(0, 2**63),
    duration=st.floats(1e-3, 20.0),
    jump=st.tuples(st.floats(-1.0, 8.0), st.floats(-0.01, 0.01), st.floats(-0.01, 0.01)),
)
def test_resolved_yaml_round_trips(
    gains: tuple[float, float, float, float],
    offset: float,
    force: float | None,
    seed: int,
    duration: float,
    jump: tuple[float, float, float],
) -> None:
    def num(value: float | None) -> str:
        return yaml.safe_dump(value).split("\n")[0]  # 1e-06 would be a string to YAML 1.1

    K, B, L, H = gains
    text = (
        MINIMAL.replace("K: 80000.0", f"K: {num(K)}")
        .replace("B: 300.0", f"B: {num(B)}")
        .replace("L: 0.0", f"L: {num(L)}")
        .replace(
            "H: 0.2",
            f"H: {num(H)}\n  limits: {{force_norm: {num(force)}}}",
        )
        .replace(
            "    torque_limit: 30.0\n  - name: right",
            f"    torque_limit: 30.0\n    offset: {num(offset)}\n  - name: right",
        )
    )
    text += (
        f"scenario:\n  seed: {seed}\n  duration: {num(duration)}\n"
        + f"  events: [{{kind: jump, t: {num(jump[0])}, "
        + f"offset: [{num(jump[1])}, {num(jump[2])}]}}]\n"
    )
    config = parse_config(text, base_dir=REPO)
    assert (config.controller.K, config.controller.limits.force_norm) == (K, force)
    assert config.joints[0].offset == offset
    assert config.scenario.seed == seed
    again = parse_config(config.resolved_yaml(), base_dir=Path("/"))
    assert again == config


def test_the_virtual_rig_simulates_the_configured_robot(in_tmp: Path) -> None:
    text = variant(
        "  kinematics: five_bar", f"  kinematics: five_bar\n  five_bar:\n    distal: {DISTAL}"
    )
    Path("x.yaml").write_text(text)
    config = load_config("x.yaml", virtual=True)
    assert config.rig.plant.geometry == config.robot.geometry
    assert "rig" not in config.to_mapping()
    mismatch = text + "rig:\n  plant:\n    geometry: {distal: 0.95}\n"
    Path("x.yaml").write_text(mismatch)
    config = load_config("x.yaml", virtual=True)
    assert config.rig.plant.geometry.distal == (0.95, 0.95) != config.robot.geometry.distal
    serial = variant(
        "  kinematics: five_bar", "  kinematics: serial_2link\n  serial_2link: {l1: 0.4, l2: 0.3}"
    )
    serial = variant("  kind: figure_eight", "  kind: hold\n  point: [0.3, 0.3]", serial)
    Path("x.yaml").write_text(serial)
    with pytest.raises(ConfigError) as info:
        load_config("x.yaml", virtual=True)
    assert str(info.value) == (
        "x.yaml:5: robot.kinematics: the virtual rig simulates a five_bar only, got serial_2link"
    )


def test_hostile_yaml_is_refused_in_one_line(in_tmp: Path) -> None:
    laughs = "a: &a [x, x, x, x, x, x, x, x, x, x]\n"
    for level in "bcdefgh":
        previous = chr(ord(level) - 1)
        laughs += (
            f"{level}: &{level} [*{previous}, *{previous}, *{previous}, *{previous}, "
            f"*{previous}, *{previous}, *{previous}, *{previous}, *{previous}, *{previous}]\n"
        )
    assert "more than 20000 values: not a configuration" in error_of(laughs)
    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(len(inspect.stack(0)) + 250)  # so that 400 levels are too deep, fast
    try:
        deep = error_of("[" * 400 + "]" * 400)
    finally:
        sys.setrecursionlimit(limit)
    assert deep == "x.yaml: nested too deeply to be a configuration"
    with pytest.raises(ConfigError) as info:
        load_config("bad\0name.yaml")
    assert str(info.value).startswith("bad\0name.yaml: cannot read the file: ")
