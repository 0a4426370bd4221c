"""Where the shipped configurations and the simulated drive's EDS are.

One copy lives in the repository's top-level ``configs/``; the wheel carries it as package
data ``psmc_hil/configs/`` (``setup.py`` maps the one onto the other). So:

- installed (``pip install .``): ``<site-packages>/psmc_hil/configs/``;
- a source checkout (editable install, or the tests): ``<repository>/configs/``.
"""

from __future__ import annotations

from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent

CONFIGS_DIR_NAME = "configs"
"""The folder's name in the repository, in the package, and on command lines (``configs/...``)."""


def configs_dir() -> Path:
    """The shipped configurations: the package's data if installed, else the repository's."""
    installed = _PACKAGE / CONFIGS_DIR_NAME
    return installed if installed.is_dir() else _PACKAGE.parent / CONFIGS_DIR_NAME


SIM_DRIVE_EDS = configs_dir() / "drives" / "psmc-sim-drive.eds"
"""The EDS of the project's simulated drive (the virtual rig's default)."""


def find_config(path: Path) -> Path:
    """``path`` if it exists; else, for ``configs/REST``, the shipped ``REST`` if that exists.

    So the README's ``--config configs/paper/A.yaml`` works from any folder after
    ``pip install .``; a file in the current directory always comes first.
    """
    if path.exists() or path.is_absolute() or path.parts[:1] != (CONFIGS_DIR_NAME,):
        return path
    shipped = configs_dir().joinpath(*path.parts[1:])
    return shipped if shipped.is_file() else path
