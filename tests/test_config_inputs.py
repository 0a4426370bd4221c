"""Inputs of a run that are not YAML values: the --config file itself (regular files only),
the EDS files (drives.eds, rig.drives[].eds), and YAML merge keys."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from psmc_hil.cli import main
from psmc_hil.config import load_config
from psmc_hil.errors import ConfigError

REPO = Path(__file__).resolve().parent.parent
VIRTUAL = REPO / "configs" / "virtual.yaml"
EDS = REPO / "configs" / "drives" / "psmc-sim-drive.eds"
MINIMAL = (REPO / "tests" / "data" / "config" / "minimal.yaml").read_text()


@pytest.fixture
def in_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.chdir(tmp_path)
    return tmp_path


def cli(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    """psmc-hil in a child process; the timeout only keeps a hang from hanging the suite."""
    program = "import sys; from psmc_hil.cli import main; sys.exit(main())"
    return subprocess.run(
        [sys.executable, "-c", program, *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


# ------------------------------------------------------------------ --config: regular files only


def test_a_fifo_as_config_is_refused_without_waiting_for_a_writer(tmp_path: Path) -> None:
    os.mkfifo(tmp_path / "pipe.yaml")
    result = cli("check-config", "pipe.yaml", cwd=tmp_path)
    assert result.returncode == 2
    assert result.stderr == "pipe.yaml: cannot read the file: not a regular file (a FIFO)\n"
    run = cli("run", "--config", "pipe.yaml", "--virtual", cwd=tmp_path)
    assert (run.returncode, run.stderr) == (2, result.stderr)


@pytest.mark.parametrize(
    ("name", "kind"), [("/dev/zero", "a character device"), (".", "a directory")]
)
def test_devices_and_directories_are_refused(
    in_tmp: Path, capsys: pytest.CaptureFixture[str], name: str, kind: str
) -> None:
    assert main(["check-config", name]) == 2
    assert capsys.readouterr().err == f"{name}: cannot read the file: not a regular file ({kind})\n"


# ------------------------------------------------------------------ EDS files


def _garbage(path: Path) -> str:
    path.write_bytes(bytes(range(256)) * 8)
    return "not an EDS: not UTF-8 text at byte 128"


def _empty(path: Path) -> str:
    path.write_bytes(b"")
    return "the file is empty, not an EDS"


def _text(path: Path) -> str:
    path.write_text("hello\n[DeviceInfo]\n")
    return "not an EDS canopen can read: File contains no section headers."


def _no_cia402(path: Path) -> str:
    path.write_text("[FileInfo]\nFileName=x.eds\n[DeviceInfo]\nVendorName=x\n")
    return "not the EDS of a CiA 402 drive: no object 0x1000,"


def _no_device_info(path: Path) -> str:
    path.write_text("[FileInfo]\nFileName=x.eds\n")
    return "not an EDS: no [DeviceInfo] section"


@pytest.mark.parametrize("make", [_garbage, _empty, _text, _no_device_info, _no_cia402])
def test_bad_drives_eds_is_a_config_error(in_tmp: Path, make: object) -> None:
    reason = make(in_tmp / "bad.eds")  # type: ignore[operator]
    Path("x.yaml").write_text(MINIMAL + "drives:\n  eds: bad.eds\n")
    with pytest.raises(ConfigError) as info:
        load_config("x.yaml")
    assert str(info.value).startswith(f"x.yaml:25: drives.eds: bad.eds: {reason}")
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("make", [_garbage, _empty, _text, _no_device_info, _no_cia402])
def test_bad_rig_eds_exits_2_before_any_frame(in_tmp: Path, make: object) -> None:
    reason = make(in_tmp / "bad.eds")  # type: ignore[operator]
    text = VIRTUAL.read_text().replace("drives/psmc-sim-drive.eds", str(EDS))
    text = text.replace("rig: {}", "rig:\n  drives:\n    - {eds: bad.eds}")
    text = text.replace("../runs/{name}-{time}.mcap", "out.mcap")
    Path("x.yaml").write_text(text)
    result = cli("run", "--config", "x.yaml", cwd=in_tmp)
    assert result.returncode == 2, result.stderr
    assert result.stderr.startswith(f"x.yaml:83: rig.drives[0].eds: bad.eds: {reason}")
    assert len(result.stderr.splitlines()) == 1
    assert not (in_tmp / "out.mcap").exists()  # nothing opened, nothing sent


def test_a_fifo_as_eds_is_refused(in_tmp: Path) -> None:
    os.mkfifo(in_tmp / "pipe.eds")
    Path("x.yaml").write_text(MINIMAL + "drives:\n  eds: pipe.eds\n")
    with pytest.raises(
        ConfigError,
        match=r"drives.eds: pipe.eds: cannot read the file: "
        r"not a regular file \(a FIFO\)$",
    ):
        load_config("x.yaml")


# ------------------------------------------------------------------ YAML merge keys


def test_merge_key_then_an_explicit_override_is_accepted(in_tmp: Path) -> None:
    text = MINIMAL.replace(
        "joints:\n  - name: left\n    node_id: 1\n    counts_per_rev: 131072\n"
        "    gear_ratio: 100\n    torque_limit: 30.0\n  - name: right\n    node_id: 2\n"
        "    counts_per_rev: 131072\n    gear_ratio: 100\n    torque_limit: 30.0\n",
        "joints:\n  - &joint\n    name: left\n    node_id: 1\n    counts_per_rev: 131072\n"
        "    gear_ratio: 100\n    torque_limit: 30.0\n  - <<: *joint\n    name: right\n"
        "    node_id: 2\n    torque_limit: 25.0\n",
    )
    assert "<<: *joint" in text
    Path("x.yaml").write_text(text)
    right = load_config("x.yaml").joints[1]
    assert (right.name, right.node_id, right.torque_limit, right.gear_ratio) == (
        "right",
        2,
        25.0,
        100.0,
    )


def test_a_key_written_twice_is_still_a_duplicate_after_a_merge(in_tmp: Path) -> None:
    text = (
        MINIMAL
        + "watchdogs:\n  <<: {overrun_streak: 5}\n  overrun_streak: 6\n  overrun_streak: 7\n"
    )
    Path("x.yaml").write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config("x.yaml")
    assert str(info.value) == (
        "x.yaml:27: watchdogs.overrun_streak: duplicate key (first written on line 26)"
    )


def test_the_first_of_several_merged_mappings_wins(in_tmp: Path) -> None:
    text = MINIMAL + "watchdogs:\n  <<: [{overrun_streak: 5}, {overrun_streak: 9}]\n"
    Path("x.yaml").write_text(text)
    assert load_config("x.yaml").watchdogs.overrun_streak == 5


def test_a_fifo_as_base_is_named_for_what_it_is(in_tmp: Path) -> None:
    os.mkfifo(in_tmp / "pipe.yaml")
    Path("x.yaml").write_text("base: pipe.yaml\n")
    with pytest.raises(ConfigError) as info:
        load_config("x.yaml")
    assert str(info.value) == "pipe.yaml: cannot read the file: not a regular file (a FIFO)"
