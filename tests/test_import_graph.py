"""The packages form a DAG: every import of psmc_hil, drivers, virtual_bus, cia402 and
psmc_native, read with ``ast``, follows the layering of docs/architecture.md.

Every ``import`` statement counts: at module level, inside functions, and inside
``if TYPE_CHECKING:`` blocks (deliberately included: a type named in a signature is a
dependency as much as a call). Layers, lowest first::

    cia402, psmc_native    (standard library only, import nothing of the project)
    core                   psmc_hil.control, .kinematics, .trajectory, .errors
    foundation             psmc_hil's stdlib/third-party-only leaves the rig shares
    drivers                → cia402
    virtual_bus            → cia402, core, foundation
    shell                  the rest of psmc_hil → drivers, cia402, core, foundation;
                           never virtual_bus
"""

from __future__ import annotations

import ast
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("psmc_hil", "drivers", "virtual_bus", "cia402")
TOP_MODULES = ("psmc_native",)

CORE = frozenset(f"psmc_hil.{m}" for m in ("control", "kinematics", "trajectory", "errors"))
#: Leaves of psmc_hil that the virtual rig reads too (the same ranges, EDS reader, shipped
#: files and real-time settings as the gateway); each imports only itself, core and libraries.
FOUNDATION = frozenset(
    f"psmc_hil.{m}"
    for m in ("config_schema", "config_ranges", "input_file", "eds_file", "package_data", "rtos")
)
#: layer → the layers it may import (itself always).
ALLOWED: dict[str, frozenset[str]] = {
    "cia402": frozenset(),
    "psmc_native": frozenset(),
    "core": frozenset(),
    "foundation": frozenset({"core"}),
    "drivers": frozenset({"cia402", "psmc_native"}),
    "virtual_bus": frozenset({"cia402", "core", "foundation", "psmc_native"}),
    "shell": frozenset({"drivers", "cia402", "core", "foundation", "psmc_native"}),
}


def layer(module: str) -> str | None:
    """The layer of a project module, ``None`` for the standard library and third parties."""
    if module in CORE:
        return "core"
    if module in FOUNDATION:
        return "foundation"
    top = module.split(".")[0]
    if top == "psmc_hil":
        return "shell"
    return top if top in PACKAGES or top in TOP_MODULES else None


def module_files(root: Path) -> Iterator[tuple[str, Path]]:
    """(module name, file) of every source of the project under ``root``."""
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            yield ".".join(parts), path
    for name in TOP_MODULES:
        if (root / f"{name}.py").is_file():
            yield name, root / f"{name}.py"


def imports(module: str, path: Path, known: set[str]) -> Iterator[tuple[str, int]]:
    """(imported project module, line) of every import statement in ``path``, anywhere."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, node.lineno
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            for alias in node.names:
                full = f"{base}.{alias.name}"
                yield (full if full in known else base), node.lineno


def edges(root: Path) -> list[tuple[str, str, str, int]]:
    """(importer, imported, file, line) of every import between project modules."""
    files = dict(module_files(root))
    known = set(files)
    found = []
    for module, path in files.items():
        for target, line in imports(module, path, known):
            if layer(target) is not None:
                found.append((module, target, str(path.relative_to(root)), line))
    return found


def forbidden(root: Path) -> list[str]:
    """Every import the layering forbids, as ``file:line: importer (layer) → imported (layer)``."""
    bad = []
    for source, target, file, line in edges(root):
        src, dst = layer(source), layer(target)
        assert src is not None and dst is not None
        if src != dst and dst not in ALLOWED[src]:
            bad.append(f"{file}:{line}: {source} ({src}) → {target} ({dst})")
    return sorted(set(bad))


def package_cycles(root: Path) -> list[list[str]]:
    """The cycles of the graph of top-level packages (each once, from its smallest name)."""
    graph: dict[str, set[str]] = {}
    for source, target, _, _ in edges(root):
        a, b = source.split(".")[0], target.split(".")[0]
        if a != b:
            graph.setdefault(a, set()).add(b)
    cycles = []

    def walk(start: str, node: str, trail: list[str]) -> None:
        for nxt in sorted(graph.get(node, ())):
            if nxt == start:
                cycles.append([*trail, start])
            elif nxt not in trail and nxt > start:
                walk(start, nxt, [*trail, nxt])

    for start in sorted(graph):
        walk(start, start, [start])
    return cycles


def test_the_packages_form_a_dag() -> None:
    assert package_cycles(ROOT) == []


def test_every_import_follows_the_layering() -> None:
    assert forbidden(ROOT) == []


def test_the_walk_sees_the_whole_project() -> None:
    # So that an empty answer above is not an empty walk.
    found = {(source, target) for source, target, _, _ in edges(ROOT)}
    assert ("drivers.cia402.codec", "cia402.objects") in found
    assert ("psmc_hil", "psmc_native") in found
    assert ("psmc_hil.gateway", "drivers.cia402.group") in found
    assert ("virtual_bus.plant", "psmc_hil.kinematics") in found


def write(root: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
    for package in PACKAGES:
        (root / package).mkdir(exist_ok=True)
        (root / package / "__init__.py").touch()
    return root


def test_it_catches_the_cycles_the_project_had(tmp_path: Path) -> None:
    """The layout before the DAG (commit 2b12ca5): the packages' ``__init__`` imported
    psmc_hil.native, and the shell imported drivers and virtual_bus inside functions."""
    root = write(
        tmp_path,
        {
            "psmc_hil/native.py": "import os\n",
            "drivers/__init__.py": "import psmc_hil.native\n",
            "virtual_bus/__init__.py": "import psmc_hil.native\n",
            "virtual_bus/spec.py": "from psmc_hil.package_data import SIM_DRIVE_EDS\n",
            "virtual_bus/__main__.py": "from psmc_hil.rtos import apply_realtime\n",
            "psmc_hil/gateway.py": (
                "def run():\n"
                "    from drivers.cia402.group import DriveGroup\n"
                "    from virtual_bus.rig import Rig\n"
            ),
            "psmc_hil/package_data.py": "",
            "psmc_hil/rtos.py": "",
        },
    )
    assert sorted(map(tuple, package_cycles(root))) == [
        ("drivers", "psmc_hil", "drivers"),
        ("psmc_hil", "virtual_bus", "psmc_hil"),
    ]
    assert sorted(forbidden(root)) == [
        "drivers/__init__.py:1: drivers (drivers) → psmc_hil.native (shell)",
        "psmc_hil/gateway.py:3: psmc_hil.gateway (shell) → virtual_bus.rig (virtual_bus)",
        "virtual_bus/__init__.py:1: virtual_bus (virtual_bus) → psmc_hil.native (shell)",
    ]


@pytest.mark.parametrize(
    "source",
    [
        "if TYPE_CHECKING:\n    from virtual_bus.spec import RigSpec\n",
        "from . import rig\n",
        "from virtual_bus import spec\n",
        "import virtual_bus.spec as spec\n",
    ],
)
def test_type_checking_and_relative_imports_count(tmp_path: Path, source: str) -> None:
    root = write(tmp_path, {"psmc_hil/log/x.py": source, "virtual_bus/spec.py": ""})
    if "from . " in source:  # psmc_hil.log.rig: inside the shell, allowed
        (root / "psmc_hil/log/rig.py").touch()
        assert forbidden(root) == []
        assert ("psmc_hil.log.x", "psmc_hil.log.rig") in {e[:2] for e in edges(root)}
        return
    assert len(forbidden(root)) == 1 and "→ virtual_bus" in forbidden(root)[0]


def test_the_core_and_the_foundation_are_leaves(tmp_path: Path) -> None:
    root = write(
        tmp_path,
        {
            "psmc_hil/kinematics.py": "from psmc_hil.config_schema import Document\n",
            "psmc_hil/config_schema.py": "def f():\n    from psmc_hil.config import load\n",
            "psmc_hil/config.py": "",
        },
    )
    assert sorted(line.split(": ", 1)[1] for line in forbidden(root)) == [
        "psmc_hil.config_schema (foundation) → psmc_hil.config (shell)",
        "psmc_hil.kinematics (core) → psmc_hil.config_schema (foundation)",
    ]


@pytest.mark.parametrize(
    ("module", "allowed"),
    [
        ("cia402.objects", {"cia402"}),
        ("drivers.cia402.codec", {"cia402", "drivers", "psmc_native"}),
        ("virtual_bus.spec", {"cia402", "psmc_hil", "psmc_native", "virtual_bus"}),
    ],
)
def test_a_package_starts_alone_with_the_native_selection_made(
    module: str, allowed: set[str]
) -> None:
    """Importing one module loads no other package than it needs, and (where it has compiled
    modules) the compiled-or-source choice is made before they load."""
    tops = "|".join((*PACKAGES, *TOP_MODULES))
    code = (
        f"import re, sys, {module}; "
        f"print(sorted({{m.split('.')[0] for m in sys.modules if re.fullmatch('({tops})', "
        "m.split('.')[0])})); "
        "n = sys.modules.get('psmc_native'); "
        "print(n is None or n.WHY_INTERPRETED != 'not selected yet')"
    )
    done = subprocess.run(
        [sys.executable, "-W", "ignore", "-c", code], capture_output=True, text=True,
        check=True, cwd=ROOT,
    )
    packages, selected = done.stdout.split("\n")[:2]
    loaded = set(ast.literal_eval(packages))
    assert module.split(".")[0] in loaded and loaded <= allowed
    assert selected == "True"
