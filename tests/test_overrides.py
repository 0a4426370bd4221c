"""``--set KEY=VALUE``: dotted-path overrides on ``run``, validated like the file."""

from __future__ import annotations

import sys
import types
from pathlib import Path

import pytest

from psmc_hil import cli
from psmc_hil.config import load_config
from psmc_hil.config_model import Config
from psmc_hil.errors import ConfigError
from psmc_hil.options import RunOptions
from psmc_hil.overrides import parse_assignment

REPO = Path(__file__).resolve().parent.parent
VIRTUAL = REPO / "configs" / "virtual.yaml"


@pytest.fixture
def gateway(monkeypatch: pytest.MonkeyPatch) -> list[Config]:
    """A stand-in psmc_hil.gateway recording the configurations it is given."""
    calls: list[Config] = []
    module = types.ModuleType("psmc_hil.gateway")

    def run_gateway(config: Config, options: RunOptions, stop: object = None) -> int:
        calls.append(config)
        return 0

    module.run_gateway = run_gateway  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "psmc_hil.gateway", module)
    return calls


def test_values_are_yaml() -> None:
    assert parse_assignment("controller.K=5.0e+4") == ("controller.K", 50000.0)
    assert parse_assignment("controller.limits.force_norm=null") == (
        "controller.limits.force_norm",
        None,
    )
    assert parse_assignment("a.b=[1, 2]") == ("a.b", [1, 2])
    assert parse_assignment("a=x=y") == ("a", "x=y")


def test_run_applies_every_set_in_order(gateway: list[Config]) -> None:
    code = cli.main(
        [
            "run", "--config", str(VIRTUAL),
            "--set", "controller.K=50000",
            "--set", "joints.1.torque_limit=12.5",
            "--set", "controller.limits.force_norm=40",
            "--set", "controller.K=60000",
            "--duration", "1",
        ]
    )  # fmt: skip
    assert code == 0
    (config,) = gateway
    assert config.controller.K == 60000.0
    assert [j.torque_limit for j in config.joints] == [30.0, 12.5]
    assert config.controller.limits.force_norm == 40.0
    assert config.scenario.duration == 1.0


def test_an_override_equals_the_same_value_written_in_the_file(tmp_path: Path) -> None:
    edited = tmp_path / "virtual.yaml"
    edited.write_text(f"base: {VIRTUAL}\ncontroller: {{H: 0.05}}\n")
    by_file = load_config(edited)
    by_set = load_config(VIRTUAL).with_overrides(settings=[("controller.H", 0.05)])
    assert by_set == by_file


@pytest.mark.parametrize(
    ("setting", "message"),
    [
        ("controller.K=-5", "(with overrides): controller.K: must be > 0, got -5"),
        ("controller.K=abc", "(with overrides): controller.K: must be a number"),
        ("controller.K=5e4", "controller.K: must be a number, got the string '5e4' (YAML"),
        ("controller.KK=5", "(with overrides): controller.KK: unknown key"),
        ("nonsense.x=1", "(with overrides): nonsense: unknown key"),
        ("joints.0.torque_limit=-1", "(with overrides): joints[0].torque_limit: must be > 0"),
        ("joints.7.torque_limit=1", "(with overrides): joints[7]: no such item (joints has 2)"),
        ("joints.left.torque_limit=1", "(with overrides): joints: is a list: index it by number"),
        ("controller.K.x=1", "(with overrides): controller.K: is 80000.0, it has no key 'x'"),
        ("controller.K", "--set controller.K: expected KEY=VALUE"),
        ("controller..K=1", "--set controller..K=1: 'controller..K' is not a dotted key path"),
        ("controller.K=[1,", "--set controller.K=[1,: the value is not YAML"),
    ],
)
def test_bad_overrides_exit_2_with_one_line_naming_the_key(
    setting: str, message: str, gateway: list[Config], capsys: pytest.CaptureFixture[str]
) -> None:
    code = cli.main(["run", "--config", str(VIRTUAL), "--set", setting])
    assert code == 2
    assert gateway == []
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert message in lines[0], lines[0]
    assert "Traceback" not in err


def test_the_error_names_the_key_as_a_file_error_does(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(VIRTUAL.read_text().replace("K: 80000.0", "K: -5"))
    (tmp_path / "drives").symlink_to(REPO / "configs" / "drives")
    with pytest.raises(ConfigError) as from_file:
        load_config(bad)
    with pytest.raises(ConfigError) as from_set:
        load_config(VIRTUAL).with_overrides(settings=[("controller.K", -5)])
    file_problem = str(from_file.value).split(": ", 1)[1]
    set_problem = str(from_set.value).split("(with overrides): ", 1)[1]
    assert set_problem == file_problem == "controller.K: must be > 0, got -5"
