"""psmc_hil.plausibility: what bring-up would refuse (from the EDS), implausible values as
warnings, and SDO aborts of bring-up named by the configuration key (psmc_hil.sdo_abort_keys)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from psmc_hil.cli import main
from psmc_hil.cli_logging import console_logging
from psmc_hil.config import load_config
from psmc_hil.errors import ConfigError
from psmc_hil.gateway import run_gateway
from psmc_hil.options import RunOptions

REPO = Path(__file__).resolve().parent.parent
VIRTUAL = REPO / "configs" / "virtual.yaml"
EDS = REPO / "configs" / "drives" / "psmc-sim-drive.eds"
SHIPPED = sorted([*(REPO / "configs").glob("*.yaml"), *(REPO / "configs" / "paper").glob("*.yaml")])


@pytest.fixture
def in_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.chdir(tmp_path)
    return tmp_path


def write(text: str, name: str = "x.yaml") -> Path:
    Path(name).write_text(text)
    return Path(name)


def virtual_with(old: str, new: str) -> str:
    """configs/virtual.yaml (EDS path made absolute) with the first ``old`` replaced."""
    text = VIRTUAL.read_text().replace("eds: drives/psmc-sim-drive.eds", f"eds: {EDS}")
    assert old in text, old
    return text.replace(old, new, 1)


def error_of(text: str) -> str:
    write(text)
    with pytest.raises(ConfigError) as info:
        load_config("x.yaml")
    message = str(info.value)
    assert "\n" not in message
    return message


def warnings_of(text: str) -> tuple[str, ...]:
    write(text)
    return load_config("x.yaml").warnings


# ------------------------------------------------------------------ what bring-up would refuse


def test_torque_limit_in_mNm_is_what_0x6072_cannot_hold(in_tmp: Path) -> None:
    message = error_of(virtual_with("torque_limit: 30.0 ", "torque_limit: 30000 "))
    assert message == (
        "x.yaml:36: joints[0].torque_limit: 30000 N·m is above what drive node 1 (simulated, "
        "EDS psmc-sim-drive.eds) accepts: max torque 0x6072 is at most 3000 ‰ of the rated "
        "0.64 N·m × gear_ratio 100 × efficiency 1, 192 N·m at the output (is it in mN·m?)"
    )


def test_the_limit_follows_the_rigs_rated_torque(in_tmp: Path) -> None:
    text = virtual_with("torque_limit: 30.0 ", "torque_limit: 150.0 ")
    write(text)
    load_config("x.yaml")  # 150 N·m < 192 N·m
    smaller = text.replace("rig: {}", "rig:\n  drives:\n    - {rated_torque: 0.32}", 1)
    assert "accepts: max torque 0x6072 is at most 3000 ‰ of the rated 0.32 N·m" in error_of(smaller)


def test_gear_ratio_of_a_hundredth_cannot_give_the_torque(in_tmp: Path) -> None:
    message = error_of(virtual_with("gear_ratio: 100", "gear_ratio: 0.01"))
    assert message.startswith("x.yaml:36: joints[0].torque_limit: 30 N·m is above what drive")
    assert "gear_ratio 0.01" in message
    assert message.endswith("check joints[0].gear_ratio and counts_per_rev too")


def test_torque_limit_below_one_step_of_0x6072(in_tmp: Path) -> None:
    message = error_of(virtual_with("torque_limit: 30.0 ", "torque_limit: 0.01 "))
    assert message.startswith("x.yaml:36: joints[0].torque_limit: 0.01 N·m is below one step")
    assert message.endswith("the drive would give no torque")


def test_hardware_limit_is_read_from_drives_eds(in_tmp: Path) -> None:
    hardware = (REPO / "tests" / "data" / "config" / "minimal.yaml").read_text()
    hardware = hardware.replace("torque_limit: 30.0", "torque_limit: 300.0", 1)
    write(hardware)
    load_config("x.yaml")  # no EDS: the rated torque is known only at bring-up
    message = error_of(hardware + f"drives:\n  eds: {EDS}\n")
    assert message.startswith(
        "x.yaml:11: joints[0].torque_limit: 300 N·m is above what drive node 1 "
        "(EDS psmc-sim-drive.eds) accepts"
    )


# ------------------------------------------------------------------ warnings


def test_counts_per_rev_that_look_like_bits_warn(in_tmp: Path) -> None:
    assert warnings_of(virtual_with("counts_per_rev: 131072 ", "counts_per_rev: 17 ")) == (
        "x.yaml:32: joints[0].counts_per_rev: 17 increments per motor revolution looks like a "
        "resolution in bits: 17 bits is 131072 increments",
    )


def test_gear_ratio_below_one_warns(in_tmp: Path) -> None:
    text = virtual_with("gear_ratio: 100", "gear_ratio: 0.5").replace(
        "torque_limit: 30.0 ", "torque_limit: 0.5 ", 1
    )
    (warning,) = warnings_of(text)
    assert warning.startswith(
        "x.yaml:33: joints[0].gear_ratio: 0.5 motor revolutions per output revolution is "
        "implausible (a gear below 1 would make the joint turn faster than its motor)"
    )


def test_soft_K_warns_with_the_error_friction_needs(in_tmp: Path) -> None:
    (warning,) = warnings_of(virtual_with("K: 80000.0 ", "K: 80.0 "))
    assert warning.startswith(
        "x.yaml:48: controller.K: 80 N/m balances the simulated plant's Coulomb friction "
        "(8 N·m at the joints, at least 13.3 N at the tool) only at an error of 166 mm"
    )


@pytest.mark.parametrize(
    ("old", "new", "key"),
    [
        ("K: 80000.0 ", "K: 8000000.0 ", "controller.K"),
        ("B: 300.0 ", "B: 16000.0 ", "controller.B"),
    ],
)
def test_gains_that_make_the_discrete_loop_unstable_warn(
    in_tmp: Path, old: str, new: str, key: str
) -> None:
    (warning,) = warnings_of(virtual_with(old, new))
    assert warning.startswith(f"x.yaml:{48 if key.endswith('K') else 49}: {key}: K = ")
    assert "make the loop unstable at loop.period = 1 ms on the simulated plant" in warning


def test_shipped_configs_have_no_warning_but_the_papers_noisy_setting_B() -> None:
    warned = {path.name: load_config(path).warnings for path in SHIPPED}
    assert warned.pop("B.yaml")[0].split(": ")[1] == "controller.B"
    assert all(not w for w in warned.values()), warned


def test_check_config_prints_warnings_and_counts_them(
    in_tmp: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    write(virtual_with("counts_per_rev: 131072 ", "counts_per_rev: 17 "))
    assert main(["check-config", "x.yaml"]) == 0
    out, err = capsys.readouterr()
    assert err.startswith("psmc-hil: warning: x.yaml:32: joints[0].counts_per_rev: 17 ")
    assert len(err.splitlines()) == 1
    assert out.strip().endswith("; 1 warning (above)")


# ------------------------------------------------------------------ SDO aborts at bring-up


def test_sdo_abort_of_bring_up_names_the_key_and_value(
    in_tmp: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A torque limit the check could not know (set on a loaded Config through the API)
    is refused by the simulated drive's 0x6072; the message says which key and value."""
    config = load_config(VIRTUAL, virtual=True).with_overrides(
        duration=0.05, log_path=in_tmp / "x.mcap"
    )
    left, right = config.joints
    config = dataclasses.replace(
        config, joints=(dataclasses.replace(left, torque_limit=300.0), right)
    )
    with console_logging():  # the CLI's handler: the gateway itself prints nothing
        assert run_gateway(config, RunOptions(virtual=True, out=in_tmp / "x.mcap")) == 3
    err = capsys.readouterr().err
    assert (
        "bring-up failed: joints[0].torque_limit = 300 N·m is above what drive node 1 accepts "
        "(0x6072:00 = 4687 ‰: SDO abort Code 0x06090031, Value of parameter written too high)"
    ) in err


def test_run_prints_the_warnings_before_it_starts(
    in_tmp: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = virtual_with("counts_per_rev: 131072 ", "counts_per_rev: 17 ")
    write(text.replace("../runs/{name}-{time}.mcap", "x.mcap"))
    assert main(["run", "--config", "x.yaml", "--duration", "0.05"]) == 0
    err = capsys.readouterr().err
    assert err.startswith("psmc-hil: warning: x.yaml:32: joints[0].counts_per_rev: 17 ")
