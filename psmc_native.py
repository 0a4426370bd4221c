"""Which modules run compiled, and the switch that runs them from their sources instead.

A top-level module of its own, standard library only and importing nothing of the project:
each package's ``__init__`` (``psmc_hil``, ``drivers``, ``virtual_bus``) imports it first, so
the selection runs before any compiled module is imported however the project is entered
(the CLI, ``python -m virtual_bus``, pytest, ``import drivers.cia402.codec`` alone, a
forkserver worker), and no package imports another just to start.

``setup.py`` compiles :data:`NATIVE_MODULES` with mypyc (one extension group; the sources stay
the only implementation) and records in ``native_build.json`` the SHA-256 of each source the
compilation read (:func:`compile_inputs`: those modules and the project modules they import,
whose constants mypyc inlines). The compiled modules call each other directly, so they run
all compiled or all from source; :func:`select` decides once per process, before any of them
is imported:

- compiled when every module has its extension file and every recorded source still has its
  hash;
- from source when ``PSMC_HIL_INTERPRETED`` is set to anything but ``""``/``0``, when nothing
  was compiled (a pure-Python install), or when a source changed since it was compiled (then
  with a warning: a stale extension would silently run old code).

``setup.py`` reads :data:`NATIVE_MODULES` from this file without importing it. The manifest
stays package data of ``psmc_hil`` (``psmc_hil/native_build.json``).
"""

from __future__ import annotations

import hashlib
import importlib.abc
import importlib.machinery
import importlib.util
import json
import os
import sys
import warnings
from collections.abc import Sequence
from importlib.machinery import ModuleSpec
from pathlib import Path
from types import ModuleType

#: The simulation's and the gateway's hot path, compiled by mypyc when the package is built.
NATIVE_MODULES: tuple[str, ...] = (
    "drivers.cia402.codec",
    "drivers.cia402.drive",
    "drivers.cia402.group",
    "drivers.cia402.units",
    "psmc_hil.clock",
    "psmc_hil.cycle",
    "psmc_hil.frame_reader",
    "psmc_hil.kinematics",
    "psmc_hil.log.cdr",
    "psmc_hil.log.mcapfile",
    "psmc_hil.log.records",
    "psmc_hil.log.ring",
    "psmc_hil.log.writer",
    "psmc_hil.loop",
    "psmc_hil.scenario",
    "psmc_hil.timing",
    "psmc_hil.watchdogs",
    "virtual_bus.bus_load",
    "virtual_bus.cia402_sim",
    "virtual_bus.drive",
    "virtual_bus.drive_application",
    "virtual_bus.drive_faults",
    "virtual_bus.drive_nmt",
    "virtual_bus.drive_pdo",
    "virtual_bus.drive_pdo_exchange",
    "virtual_bus.drive_plant_coupling",
    "virtual_bus.drive_timers",
    "virtual_bus.faults",
    "virtual_bus.frame_timing",
    "virtual_bus.medium",
    "virtual_bus.plant",
    "virtual_bus.port",
)

#: Set to run every module of :data:`NATIVE_MODULES` from its source.
INTERPRETED_ENV = "PSMC_HIL_INTERPRETED"
#: Written by ``setup.py`` next to this file: module name → SHA-256 of the compiled source.
MANIFEST_NAME = "native_build.json"

_ROOT = Path(__file__).resolve().parent
#: The project's packages (a native module's imports among them are inputs of its compilation).
_PACKAGES = frozenset({"psmc_hil", "drivers", "virtual_bus", "cia402"})


def source_path(module: str, root: Path = _ROOT) -> Path:
    """The ``.py`` file of ``module`` under ``root``."""
    return root.joinpath(*module.split(".")).with_suffix(".py")


def module_file(module: str, root: Path = _ROOT) -> Path | None:
    """The source of a project module or package under ``root``, or None (not the project's)."""
    if module.split(".")[0] not in _PACKAGES:
        return None
    for path in (source_path(module, root), root.joinpath(*module.split("."), "__init__.py")):
        if path.is_file():
            return path
    return None


def compile_inputs(root: Path = _ROOT) -> list[str]:
    """The native modules and the project modules they import: mypyc inlines the ``Final``
    constants it imports from them (an object index of ``cia402.objects``, a poll period), so
    a change to any of them makes the extensions stale."""
    import ast  # at build time only: not on every start

    found = set(NATIVE_MODULES)
    for module in NATIVE_MODULES:
        path = source_path(module, root)
        for node in ast.walk(ast.parse(path.read_bytes(), str(path))):
            if isinstance(node, ast.Import):
                found.update(alias.name for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                found.update([node.module, *(f"{node.module}.{a.name}" for a in node.names)])
    return sorted(m for m in found if module_file(m, root) is not None)


def source_digest(path: Path) -> str:
    """SHA-256 of a source file, hex."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _extension_exists(module: str) -> bool:
    stem = source_path(module)
    return any(
        stem.with_name(stem.stem + suffix).is_file()
        for suffix in importlib.machinery.EXTENSION_SUFFIXES
    )


def _decide() -> tuple[bool, str]:
    """(run compiled?, why not) for this process."""
    if os.environ.get(INTERPRETED_ENV, "") not in ("", "0"):
        return False, f"{INTERPRETED_ENV} is set"
    manifest_file = _ROOT / "psmc_hil" / MANIFEST_NAME
    if not manifest_file.is_file():
        return False, "not compiled"
    try:
        manifest = json.loads(manifest_file.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        manifest = {}
    stale = [m for m in NATIVE_MODULES if not _extension_exists(m) or m not in manifest]
    for module, digest in manifest.items():
        path = module_file(module)
        if module not in stale and (path is None or source_digest(path) != digest):
            stale.append(module)
    if stale:
        return False, f"changed since compiled: {', '.join(stale)}"
    return True, ""


class _SourceFinder(importlib.abc.MetaPathFinder):
    """Loads the native modules from their ``.py`` files (ahead of the extension files)."""

    def find_spec(
        self,
        fullname: str,
        path: Sequence[str] | None,
        target: ModuleType | None = None,
    ) -> ModuleSpec | None:
        if fullname not in NATIVE_MODULES:
            return None
        source = source_path(fullname)
        if not source.is_file():
            return None
        return importlib.util.spec_from_file_location(fullname, source)


#: Set by :func:`select`: the native modules run compiled in this process, or why not.
COMPILED = False
WHY_INTERPRETED = "not selected yet"


def select() -> None:
    """Decide compiled or source for this process, once (each package's ``__init__`` calls it).

    From source: a finder ahead of the extension files loads every native module's ``.py``.
    """
    global COMPILED, WHY_INTERPRETED
    if WHY_INTERPRETED != "not selected yet":
        return
    COMPILED, WHY_INTERPRETED = _decide()
    if COMPILED:
        return
    sys.meta_path.insert(0, _SourceFinder())
    if WHY_INTERPRETED.startswith("changed"):
        warnings.warn(
            f"psmc-hil runs its compiled modules from source ({WHY_INTERPRETED}); "
            "rebuild with `pip install -e .`",
            RuntimeWarning,
            stacklevel=2,
        )
