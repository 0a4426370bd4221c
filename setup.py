"""Build: compile the hot path (psmc_native.py NATIVE_MODULES) with mypyc.

Also the package list: the four packages, the top-level module ``psmc_native`` (which of them
run compiled, imported first by each package), and the top-level ``configs/`` (one copy in the
repository, where the README's ``configs/...`` paths point) carried in the wheel as the package
data ``psmc_hil/configs/`` (:mod:`psmc_hil.package_data` finds either). Everything else is in
pyproject.toml. The compiled modules are the same sources, type-checked
and translated to C; ``PSMC_HIL_PURE=1`` at build time (or no C compiler) installs pure
Python. ``native_build.json`` records the SHA-256 of each source the compilation read, so that
``psmc_native`` can tell a stale extension from a current one.
"""

from __future__ import annotations

import json
import os
import runpy
import shutil
import sysconfig
from pathlib import Path

from setuptools import Extension, find_packages, setup
from setuptools.command.build_ext import build_ext

ROOT = Path(__file__).resolve().parent
NATIVE = runpy.run_path(str(ROOT / "psmc_native.py"), run_name="psmc_native_build")
#: Each compiled source's SHA-256, taken just before mypyc reads it: a source edited while the
#: build runs then differs from its record, and runs from source with a warning (a digest taken
#: after compiling recorded the edited file for the old code).
DIGESTS: dict[str, str] = {}


def _digests() -> dict[str, str]:
    """SHA-256 of every source the compilation reads (``psmc_native.compile_inputs``)."""
    return {
        module: NATIVE["source_digest"](NATIVE["module_file"](module, ROOT))
        for module in NATIVE["compile_inputs"](ROOT)
    }


def _want_native() -> bool:
    if os.environ.get("PSMC_HIL_PURE", "") not in ("", "0"):
        return False
    compiler = (sysconfig.get_config_var("CC") or "cc").split()[0]
    if shutil.which(compiler) is None:
        print(f"psmc-hil: no C compiler ({compiler}): installing pure Python")
        return False
    return True


class BuildExtWithManifest(build_ext):
    """build_ext, then ``psmc_hil/native_build.json`` beside the compiled modules."""

    def run(self) -> None:
        if self.inplace:
            self._remove_stale_extensions()
        for ext in self.extensions:  # so that what exists afterwards was built by this run
            Path(self.get_ext_fullpath(ext.name)).unlink(missing_ok=True)
        super().run()
        base = ROOT if self.inplace else Path(self.build_lib)
        target = base / "psmc_hil" / NATIVE["MANIFEST_NAME"]
        if not all(Path(self.get_ext_fullpath(ext.name)).is_file() for ext in self.extensions):
            # The extensions are optional: a failed compile (no Python headers, say) leaves a
            # pure-Python install, which psmc_native recognises by the missing manifest.
            target.unlink(missing_ok=True)
            print("psmc-hil: compiling the hot path failed: installed pure Python (slower)")
            return
        manifest = dict(DIGESTS) or _digests()
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n", encoding="utf-8")

    def _remove_stale_extensions(self) -> None:
        """In a source tree: delete extension files of modules no longer compiled (they would
        shadow their ``.py``)."""
        suffix = sysconfig.get_config_var("EXT_SUFFIX")
        for package in ("psmc_hil", "drivers", "virtual_bus", "cia402"):
            for lib in (ROOT / package).rglob(f"*{suffix}"):
                module = ".".join(lib.relative_to(ROOT).with_name(lib.name[: -len(suffix)]).parts)
                if module not in NATIVE["NATIVE_MODULES"]:
                    lib.unlink()


def _extensions() -> list[Extension]:
    if not _want_native():
        return []
    from mypyc.build import mypycify

    modules = NATIVE["NATIVE_MODULES"]
    sources = [str(NATIVE["source_path"](m, ROOT).relative_to(ROOT)) for m in modules]
    DIGESTS.update(_digests())
    # The same translation wherever it is built (an isolated build environment has no runtime
    # dependencies installed; a development one may): installed packages are not read, so
    # python-can, canopen and numpy are Any to the compiler, never checked at run time.
    options = ["--no-site-packages", "--no-warn-unused-ignores"]
    extensions: list[Extension] = mypycify(
        options + sources, opt_level="3", debug_level="0", group_name="psmc_hil_native"
    )
    for extension in extensions:
        extension.optional = True
    return extensions


setup(
    packages=[
        *find_packages(include=["psmc_hil*", "drivers*", "virtual_bus*", "cia402*"]),
        "psmc_hil.configs",
    ],
    package_dir={"psmc_hil.configs": "configs"},
    py_modules=["psmc_native"],
    ext_modules=_extensions(),
    cmdclass={"build_ext": BuildExtWithManifest},
)
