"""psmc_hil.cli: commands, overrides handed to the gateway, exit codes, one-line errors."""

from __future__ import annotations

import argparse
import subprocess
import sys
import types
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

import psmc_hil
from psmc_hil import cli
from psmc_hil.config_model import Config
from psmc_hil.errors import ConfigError, HilError, SingularPoseError
from psmc_hil.options import RunOptions

REPO = Path(__file__).resolve().parent.parent
DATA = Path(__file__).resolve().parent / "data" / "config"
SHIPPED = sorted(
    [
        REPO / "configs" / "virtual.yaml",
        REPO / "configs" / "virtual-realtime.yaml",
        REPO / "configs" / "robot-example.yaml",
        *(REPO / "configs" / "paper").glob("*.yaml"),
    ]
)


def one_line(text: str) -> str:
    lines = text.splitlines()
    assert len(lines) == 1, text
    assert "Traceback" not in text
    return lines[0]


@pytest.fixture
def gateway(monkeypatch: pytest.MonkeyPatch) -> list[tuple[Config, RunOptions]]:
    """A stand-in psmc_hil.gateway recording its calls; returns 0 unless told otherwise."""
    calls: list[tuple[Config, RunOptions]] = []
    module = types.ModuleType("psmc_hil.gateway")
    behaviour: dict[str, Callable[[], int]] = {"run": lambda: 0}

    def run_gateway(config: Config, options: RunOptions, stop: object = None) -> int:
        calls.append((config, options))
        return behaviour["run"]()

    module.run_gateway = run_gateway  # type: ignore[attr-defined]
    module.behaviour = behaviour  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "psmc_hil.gateway", module)
    return calls


def set_gateway(behaviour: Callable[[], int]) -> None:
    sys.modules["psmc_hil.gateway"].behaviour["run"] = behaviour


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_check_config_accepts_every_shipped_config(
    path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["check-config", str(path)]) == 0
    out = one_line(capsys.readouterr().out)
    assert out.startswith(f"ok: {path} (2 joints, five_bar, ")


def test_check_config_summary(capsys: pytest.CaptureFixture[str]) -> None:
    path = REPO / "configs" / "virtual.yaml"
    assert cli.main(["check-config", str(path)]) == 0
    assert (
        capsys.readouterr().out
        == f"ok: {path} (2 joints, five_bar, figure_eight, 9 s, virtual rig)\n"
    )


@pytest.mark.parametrize(
    ("name", "expected"),
    [
        ("not-yaml.yaml", "not-yaml.yaml:2: not valid YAML"),
        ("empty.yaml", "empty.yaml: the file is empty"),
        ("absent.yaml", "absent.yaml: cannot read the file"),
        ("top-list.yaml", "top-list.yaml: the top level must be a mapping"),
        ("uses-base-bad.yaml", "base-bad.yaml:19: controller.K: must be > 0, got -5"),
    ],
)
def test_check_config_rejects_with_one_line_and_exit_2(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], name: str, expected: str
) -> None:
    monkeypatch.chdir(DATA)
    assert cli.main(["check-config", name]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert one_line(captured.err).startswith(expected)


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["--version"]) == 0
    assert capsys.readouterr().out == f"psmc-hil {psmc_hil.__version__}\n"


@pytest.mark.parametrize(
    "argv",
    [
        ["fly"],
        [],
        ["run"],
        ["check-config"],
        ["run", "--config", "x.yaml", "--duration", "soon"],
        ["--virtual", "check-config", "x.yaml"],
    ],
    ids=[
        "unknown-command",
        "nothing",
        "run-without-config",
        "check-without-file",
        "bad-float",
        "virtual-with-command",
    ],
)
def test_usage_errors_exit_2(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert "usage: psmc-hil" in err and "Traceback" not in err


def test_run_applies_overrides_and_options(
    gateway: list[tuple[Config, RunOptions]], tmp_path: Path
) -> None:
    out = tmp_path / "o.mcap"
    code = cli.main(
        [
            "run",
            "--config",
            str(REPO / "configs" / "paper" / "C.yaml"),
            "--duration",
            "2.5",
            "--seed",
            "7",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    ((config, options),) = gateway
    assert config.scenario.duration == 2.5 and config.scenario.seed == 7
    assert config.log.path == str(out)
    assert config.controller.H == 0.2 and config.controller.limits.force_norm == 40.0
    # A virtual_bus configuration runs on the virtual rig without --virtual.
    assert options == RunOptions(
        virtual=True, realtime=False, duration=2.5, out=out, seed=7, progress=False
    )


def test_run_virtual_on_a_hardware_config(gateway: list[tuple[Config, RunOptions]]) -> None:
    assert (
        cli.main(
            [
                "run",
                "--config",
                str(REPO / "configs" / "robot-example.yaml"),
                "--virtual",
                "--realtime",
            ]
        )
        == 0
    )
    ((config, options),) = gateway
    assert options.virtual and options.realtime
    assert config.is_virtual and config.rig is not None
    assert config.bus.channel == "can0"
    assert config.scenario.duration == 10.0


def test_hardware_config_runs_on_its_bus(gateway: list[tuple[Config, RunOptions]]) -> None:
    assert cli.main(["run", "--config", str(REPO / "configs" / "robot-example.yaml")]) == 0
    ((config, options),) = gateway
    assert not options.virtual and config.bus.interface == "socketcan" and config.rig is None


def test_default_virtual_finds_the_repository_config(
    gateway: list[tuple[Config, RunOptions]], monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.chdir(tmp_path)  # no ./configs here: falls back to the repository's
    assert cli.main(["--virtual"]) == 0
    ((config, options),) = gateway
    assert config.source_path == REPO / "configs" / "virtual.yaml"
    assert options == RunOptions(virtual=True)


def test_default_virtual_prefers_the_current_directory(
    gateway: list[tuple[Config, RunOptions]], monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    (tmp_path / "configs").mkdir()
    text = (REPO / "configs" / "virtual.yaml").read_text()
    text = text.replace("duration: 9.0", "duration: 1.5")
    text = text.replace("eds: drives/psmc-sim-drive.eds", "eds: null")
    (tmp_path / "configs" / "virtual.yaml").write_text(text)
    monkeypatch.chdir(tmp_path)
    assert cli.main(["--virtual"]) == 0
    ((config, _),) = gateway
    assert config.scenario.duration == 1.5


def test_default_virtual_missing(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(cli, "DEFAULT_VIRTUAL_CONFIG", Path("configs") / "nowhere.yaml")
    assert cli.main(["--virtual"]) == 2
    assert one_line(capsys.readouterr().err).startswith("configs/nowhere.yaml: not found here")


def test_bad_override_exits_2(
    gateway: list[tuple[Config, RunOptions]], capsys: pytest.CaptureFixture[str]
) -> None:
    code = cli.main(["run", "--config", str(REPO / "configs" / "virtual.yaml"), "--duration", "-1"])
    assert code == 2 and gateway == []
    assert one_line(capsys.readouterr().err) == (
        f"{REPO}/configs/virtual.yaml (with overrides): scenario.duration: must be > 0, got -1.0"
    )


def _raise(exc: BaseException) -> Callable[[], int]:
    def run() -> int:
        raise exc

    return run


@pytest.mark.parametrize(
    ("behaviour", "code", "line"),
    [
        (lambda: 3, 3, None),
        (lambda: 0, 0, None),
        (
            _raise(SingularPoseError("q = (0, 0) is singular")),
            3,
            "psmc-hil: SingularPoseError: q = (0, 0) is singular",
        ),
        (
            _raise(HilError("drive 2 lost\nheartbeat")),
            3,
            "psmc-hil: HilError: drive 2 lost heartbeat",
        ),
        (_raise(ConfigError("x.yaml: rig: bad")), 2, "psmc-hil: error: x.yaml: rig: bad"),
        (
            _raise(PermissionError(13, "Permission denied")),
            2,
            "psmc-hil: error: [Errno 13] Permission denied",
        ),
        (_raise(KeyboardInterrupt()), 130, "psmc-hil: interrupted"),
    ],
    ids=["safe-stop", "done", "hil-error", "multi-line", "config-error", "os-error", "sigint"],
)
def test_gateway_outcomes_map_to_exit_codes(
    gateway: list[tuple[Config, RunOptions]],
    capsys: pytest.CaptureFixture[str],
    behaviour: Callable[[], int],
    code: int,
    line: str | None,
) -> None:
    set_gateway(behaviour)
    assert cli.main(["run", "--config", str(REPO / "configs" / "virtual.yaml")]) == code
    err = capsys.readouterr().err
    if line is None:
        assert err == ""
    else:
        assert one_line(err) == line


def test_drive_errors_map_to_exit_codes(
    gateway: list[tuple[Config, RunOptions]], capsys: pytest.CaptureFixture[str]
) -> None:
    from drivers.errors import DriveConfigError, DriveError

    set_gateway(_raise(DriveConfigError("bus load 93% above 80%")))
    assert cli.main(["run", "--config", str(REPO / "configs" / "virtual.yaml")]) == 2
    assert one_line(capsys.readouterr().err) == "psmc-hil: error: bus load 93% above 80%"
    set_gateway(_raise(DriveError("node 1: EMCY 0x3220")))
    assert cli.main(["run", "--config", str(REPO / "configs" / "virtual.yaml")]) == 3
    assert one_line(capsys.readouterr().err) == "psmc-hil: DriveError: node 1: EMCY 0x3220"


def test_replay_is_delegated(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    seen: list[argparse.Namespace] = []
    module = types.ModuleType("psmc_hil.replay.cli")

    def add_arguments(parser: argparse.ArgumentParser) -> None:
        parser.add_argument("file")
        parser.add_argument("--json", action="store_true")

    def run(args: argparse.Namespace) -> int:
        seen.append(args)
        if args.file == "broken.mcap":
            raise HilError("broken.mcap: not an MCAP file")
        return 0

    module.add_arguments = add_arguments  # type: ignore[attr-defined]
    module.run = run  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "psmc_hil.replay.cli", module)
    assert cli.main(["replay", "run.mcap", "--json"]) == 0
    assert seen[0].file == "run.mcap" and seen[0].json
    assert cli.main(["replay", "broken.mcap"]) == 2
    assert (
        one_line(capsys.readouterr().err) == "psmc-hil replay: error: broken.mcap: not an MCAP file"
    )
    assert cli.main(["replay", "--bogus"]) == 2


def _console(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    code = "import sys; from psmc_hil.cli import main; sys.exit(main())"
    return subprocess.run(
        [sys.executable, "-c", code, *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )


def test_console_exit_codes_in_a_subprocess(tmp_path: Path) -> None:
    (tmp_path / "x.yaml").write_text(
        "bus:\n  interface: socketcan\n  channel: can0\n  bitrate: true\n"
    )
    bad = _console("check-config", "x.yaml", cwd=tmp_path)
    assert bad.returncode == 2 and bad.stdout == ""
    assert one_line(bad.stderr) == "x.yaml:4: bus.bitrate: must be an integer, got the boolean true"
    good = _console("check-config", str(REPO / "configs" / "robot-example.yaml"), cwd=tmp_path)
    assert good.returncode == 0, good.stderr
    unknown = _console("fly", cwd=tmp_path)
    assert unknown.returncode == 2 and "invalid choice: 'fly'" in unknown.stderr


def test_an_interface_that_cannot_be_opened_exits_2_before_anything_runs(tmp_path: Path) -> None:
    """A hardware config whose SocketCAN channel does not exist (here: no CAN in the kernel,
    or no such device): one line, exit 2, no log; the channel is one no robot has."""
    text = (REPO / "configs" / "robot-example.yaml").read_text(encoding="utf-8")
    assert "  channel: can0\n" in text
    config = tmp_path / "robot.yaml"
    config.write_text(text.replace("  channel: can0\n", "  channel: psmc-nocan9\n"))
    out = tmp_path / "never.mcap"
    run = _console("run", "--config", str(config), "--out", str(out), cwd=tmp_path)
    assert run.returncode == 2, run.stderr
    line = one_line(run.stderr)
    assert line.startswith("psmc-hil: error: cannot open CAN bus socketcan:psmc-nocan9: "), line
    assert not out.exists() and run.stdout == ""


def test_parser_lists_every_command() -> None:
    parser: Any = cli.build_parser()
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    assert sorted(commands.choices) == ["check-config", "replay", "run", "sweep"]
