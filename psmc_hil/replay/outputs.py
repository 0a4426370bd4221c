"""Checks on the files ``psmc-hil replay`` writes (``--export``, ``--repair``, ``--plot``).

The rule of ``run --out`` (DESIGN.md "Usability"): an existing file is refused unless
``--force``, an input of the command is never written over (not even with ``--force``),
and the suffix must say what the file is.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

#: Suffixes ``--plot`` accepts: the formats matplotlib's Agg canvas writes.
PLOT_SUFFIXES = (".png", ".pdf", ".svg", ".jpg", ".jpeg", ".webp", ".tif", ".tiff", ".eps")


def output_problem(
    out: Path,
    inputs: Sequence[Path],
    *,
    force: bool,
    option: str,
    suffixes: Sequence[str] = (),
) -> str | None:
    """What forbids writing ``out`` (one line naming ``option``), or None.

    :param out: the file to write. :param inputs: the command's input files.
    :param force: ``--force`` was given. :param option: the option, for the message.
    :param suffixes: accepted suffixes (lower case, with the dot); empty: any.
    """
    if suffixes and out.suffix.lower() not in suffixes:
        given = f"suffix {out.suffix!r}" if out.suffix else "no suffix"
        return f"{option} {out}: {given}; use one of {', '.join(suffixes)}"
    if not out.exists():
        return None
    for source in inputs:
        if _same_file(out, source):
            return f"{option} {out} is the input {source}; write to another file"
    if out.is_dir():
        return f"{option} {out} is a directory"
    if not force:
        return f"{option} {out} exists; give --force to replace it"
    return None


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False
