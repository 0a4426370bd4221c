"""The compiled hot path (psmc_native.py): same results as the sources, never stale code.

Each check runs in a fresh interpreter, because the choice between compiled and source is made
once per process. Where the install is pure Python (no C compiler at build time, or
``PSMC_HIL_PURE=1``), the comparisons run source against source and still pass; the first test
says which case this is.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader

import psmc_native as native

ROOT = Path(__file__).resolve().parent.parent

PROBE = (
    "import sys, psmc_native as n, virtual_bus.plant as p; "
    "print(n.COMPILED, p.__file__.endswith('.py'), n.WHY_INTERPRETED, sep='|')"
)


def environment(extra: dict[str, str]) -> dict[str, str]:
    """This process's environment without the interpreted switch, plus ``extra``."""
    env = {k: v for k, v in os.environ.items() if k != native.INTERPRETED_ENV}
    env.update(extra)
    return env


def copy_packages(tmp: Path) -> Path:
    """A copy of the packages (with any compiled files in them) and ``psmc_native`` under
    ``tmp``."""
    copy = tmp / "tree"
    for package in ("psmc_hil", "drivers", "virtual_bus", "cia402"):
        shutil.copytree(ROOT / package, copy / package)
    shutil.copy2(ROOT / "psmc_native.py", copy / "psmc_native.py")
    return copy


def probe(env_extra: dict[str, str], root: Path = ROOT) -> tuple[bool, bool, str, str]:
    """(compiled?, plant loaded from .py?, why not compiled, stderr) in a fresh interpreter."""
    env = environment(env_extra)
    env["PYTHONPATH"] = str(root)
    done = subprocess.run(
        [sys.executable, "-c", PROBE], capture_output=True, text=True, check=True, env=env,
        cwd=root,
    )
    compiled, from_source, why = done.stdout.strip().split("|")
    return compiled == "True", from_source == "True", why, done.stderr


def test_this_process_runs_what_native_says() -> None:
    import virtual_bus.plant

    assert (not virtual_bus.plant.__file__.endswith(".py")) == native.COMPILED
    print(f"native modules compiled: {native.COMPILED} ({native.WHY_INTERPRETED or 'current'})")


def test_every_native_module_is_loaded_the_chosen_way() -> None:
    code = (
        "import importlib, psmc_native as n; "
        "print(sorted({importlib.import_module(m).__file__.endswith('.py') "
        "for m in n.NATIVE_MODULES}))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT
    ).stdout.strip()
    assert out == ("[False]" if native.COMPILED else "[True]")


def test_the_environment_switch_runs_the_sources() -> None:
    compiled, from_source, why, _ = probe({native.INTERPRETED_ENV: "1"})
    assert (compiled, from_source) == (False, True)
    assert native.INTERPRETED_ENV in why


@pytest.mark.skipif(not native.COMPILED, reason="needs a compiled install")
def test_a_changed_source_is_run_from_source_with_a_warning(tmp_path: Path) -> None:
    # A copy of the tree with the compiled files, where one source then changes.
    copy = copy_packages(tmp_path)
    for lib in ROOT.glob("psmc_hil_native__mypyc*"):
        shutil.copy2(lib, copy / lib.name)
    assert probe({}, copy)[:2] == (True, False)
    plant = copy / "virtual_bus" / "plant.py"
    plant.write_text(plant.read_text(encoding="utf-8") + "\n# edited\n", encoding="utf-8")
    compiled, from_source, why, stderr = probe({}, copy)
    assert (compiled, from_source) == (False, True)
    assert "virtual_bus.plant" in why and "rebuild" in stderr


def test_a_changed_constant_of_an_imported_module_is_run_from_source(tmp_path: Path) -> None:
    """Measured: ``drivers.cia402.listener.NOTIFIER_POLL_S`` changed from 20 to 2 ms, and the
    compiled ``drivers.cia402.group`` went on using 20 ms (mypyc had inlined the constant)
    while the sources' check found nothing changed. An imported module is an input too."""
    copy = copy_packages(tmp_path)
    for lib in ROOT.glob("psmc_hil_native__mypyc*"):
        shutil.copy2(lib, copy / lib.name)
    if not probe({}, copy)[0]:
        pytest.skip("pure-Python install: nothing compiled")
    listener = copy / "drivers" / "cia402" / "listener.py"
    text = listener.read_text(encoding="utf-8")
    listener.write_text(text.replace("NOTIFIER_POLL_S: Final = ", "NOTIFIER_POLL_S: Final = 1 + "),
                        encoding="utf-8")
    compiled, from_source, why, stderr = probe({}, copy)
    assert (compiled, from_source) == (False, True)
    assert "drivers.cia402.listener" in why and "rebuild" in stderr


def test_a_missing_or_broken_manifest_means_source(tmp_path: Path) -> None:
    copy = copy_packages(tmp_path)
    manifest = copy / "psmc_hil" / native.MANIFEST_NAME
    manifest.unlink(missing_ok=True)
    assert probe({}, copy)[:3] == (False, True, "not compiled")
    manifest.write_text("{not json", encoding="utf-8")
    assert probe({}, copy)[:2] == (False, True)


def test_the_manifest_lists_every_source_the_compilation_read() -> None:
    manifest = ROOT / "psmc_hil" / native.MANIFEST_NAME
    if not manifest.is_file():
        pytest.skip("pure-Python install: no manifest")
    recorded = json.loads(manifest.read_text(encoding="utf-8"))
    assert sorted(recorded) == native.compile_inputs()
    assert set(native.NATIVE_MODULES) <= set(recorded)
    assert "cia402.objects" in recorded  # the object dictionary's indexes, inlined


def _run_log(tmp: Path, name: str, env_extra: dict[str, str]) -> list[tuple[str, int, bytes]]:
    config = tmp / "run.yaml"
    config.write_text(
        f"base: {ROOT / 'configs' / 'virtual.yaml'}\n"
        "scenario:\n  seed: 3\n  t0: -0.2\n  events:\n"
        "    - {kind: power_cut, start: 0.1, end: 0.3}\n"
        "    - {kind: jump, t: 0.5, offset: [0.02, 0.0]}\n",
        encoding="utf-8",
    )
    out = tmp / f"{name}.mcap"
    env = environment(env_extra)
    subprocess.run(
        [sys.executable, "-c", "import sys; from psmc_hil.cli import main; sys.exit(main())",
         "run", "--config", str(config), "--virtual", "--duration", "0.8", "--out", str(out)],
        capture_output=True, text=True, check=True, env=env, cwd=ROOT,
    )
    with out.open("rb") as f:
        # the log times start at each run's real start (docs/mcap.md "Time"): compare the data
        # and the log times relative to the first message
        messages = [(ch.topic, m.log_time, m.data) for _, ch, m in make_reader(f).iter_messages()]
    first = messages[0][1]
    return [(topic, t - first, data) for topic, t, data in messages]


def test_compiled_and_source_runs_log_identical_message_data(tmp_path: Path) -> None:
    """The compiled modules are the sources: a lockstep run logs the same bytes either way
    (every frame both ways, every cycle's state, the events)."""
    compiled = _run_log(tmp_path, "compiled", {})
    source = _run_log(tmp_path, "source", {native.INTERPRETED_ENV: "1"})
    assert len(compiled) > 3000
    assert compiled == source
