"""The gateway reaches the virtual rig only through the entry point ``psmc_hil.rigs:virtual``."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from psmc_hil import rig_seam
from psmc_hil.cli import main

ROOT = Path(__file__).resolve().parent.parent


def test_the_entry_point_is_the_virtual_bus_provider() -> None:
    from virtual_bus.rig_provider import PROVIDER

    assert rig_seam.virtual_rig() is PROVIDER


def test_reading_a_virtual_config_imports_the_rig_through_the_seam_only() -> None:
    """The configuration reads the rig's spec, but not the simulation (loaded to build it)."""
    code = (
        "import sys; from psmc_hil.config import load_config; "
        "c = load_config('configs/virtual.yaml', virtual=True); "
        "print(type(c.rig).__module__, 'virtual_bus.rig_provider' in sys.modules, "
        "'virtual_bus.medium' in sys.modules)"
    )
    done = subprocess.run(
        [sys.executable, "-W", "ignore", "-c", code], capture_output=True, text=True,
        check=True, cwd=ROOT,
    )
    assert done.stdout.split() == ["virtual_bus.spec", "True", "False"]


def test_without_the_rig_installed_a_virtual_run_is_a_one_line_error(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(rig_seam, "entry_points", lambda **_: ())
    rig_seam.virtual_rig.cache_clear()
    try:
        assert main(["--virtual", "--duration", "0.1"]) == 2
    finally:
        rig_seam.virtual_rig.cache_clear()
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert "the virtual rig is not installed" in err and "'psmc_hil.rigs'" in err
