"""The wheel carries the shipped configurations and the EDS, and they work from where it installs.

Builds the wheel from a copy of the source tree (pure Python, ``PSMC_HIL_PURE=1``; no build
isolation, so nothing is downloaded: the test extra has setuptools' build requirements), unpacks
it into a folder outside the repository and runs the package from there.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
SHIPPED = [
    "virtual.yaml",
    "virtual-realtime.yaml",
    "robot-example.yaml",
    "paper/A.yaml",
    "paper/B.yaml",
    "paper/C.yaml",
    "paper/D.yaml",
    "drives/psmc-sim-drive.eds",
    "foxglove/psmc-hil-layout.json",
]
_SOURCES = (
    "psmc_hil", "drivers", "virtual_bus", "cia402", "psmc_native.py", "configs", "setup.py",
    "pyproject.toml", "README.md",
)


@pytest.fixture(scope="module")
def unpacked(tmp_path_factory: pytest.TempPathFactory) -> Path:
    work = tmp_path_factory.mktemp("wheel")
    source = work / "src"
    source.mkdir()
    ignore = shutil.ignore_patterns("__pycache__", "*.so", "native_build.json", "*.egg-info")
    for name in _SOURCES:
        item = REPO / name
        if item.is_dir():
            shutil.copytree(item, source / name, ignore=ignore)
        else:
            shutil.copy2(item, source / name)
    env = {**os.environ, "PSMC_HIL_PURE": "1"}
    build = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", ".", "--no-deps", "--no-build-isolation",
         "-q", "-w", str(work / "dist")],
        cwd=source, env=env, capture_output=True, text=True, timeout=600, check=False,
    )
    assert build.returncode == 0, build.stderr
    (wheel,) = (work / "dist").glob("psmc_hil-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    missing = [f for f in SHIPPED if f"psmc_hil/configs/{f}" not in names]
    assert not missing, sorted(names)
    site = work / "site"
    zipfile.ZipFile(wheel).extractall(site)
    return site


def _python(site: Path, code: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(site)}
    return subprocess.run(
        [sys.executable, "-c", code], cwd=cwd, env=env, capture_output=True, text=True,
        timeout=120, check=False,
    )


def test_installed_package_finds_its_configs_and_eds(unpacked: Path, tmp_path: Path) -> None:
    code = (
        "import psmc_hil.package_data as d, virtual_bus.spec as s; "
        "print(d.configs_dir()); print(s.DEFAULT_EDS)"
    )
    run = _python(unpacked, code, tmp_path)
    assert run.returncode == 0, run.stderr
    configs, eds = run.stdout.split()
    assert Path(configs) == unpacked / "psmc_hil" / "configs"
    assert Path(eds) == unpacked / "psmc_hil" / "configs" / "drives" / "psmc-sim-drive.eds"


def test_shipped_config_paths_resolve_inside_the_package(unpacked: Path, tmp_path: Path) -> None:
    """``configs/paper/A.yaml`` from a folder without configs/: the shipped file, whose base
    and EDS resolve inside the package; its log goes to ./runs/ of that folder."""
    code = (
        "import sys; from datetime import datetime, UTC; from pathlib import Path; "
        "from psmc_hil.package_data import find_config; from psmc_hil.config import load_config; "
        "c = load_config(find_config(Path('configs/paper/A.yaml'))); "
        "print(c.source_path); print(c.drives.eds); "
        "print(c.output_path(datetime(2026, 1, 2, tzinfo=UTC)))"
    )
    run = _python(unpacked, code, tmp_path)
    assert run.returncode == 0, run.stderr
    source, eds, log = run.stdout.split()
    package = unpacked / "psmc_hil" / "configs"
    assert Path(source) == package / "paper" / "A.yaml"
    assert Path(eds) == package / "drives" / "psmc-sim-drive.eds"
    assert Path(log) == tmp_path / "runs" / "A-20260102T000000Z.mcap"
