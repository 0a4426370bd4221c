"""The rule for every file a command writes (DESIGN.md "Usability"): ``run``'s log and
``replay``'s ``--export``, ``--repair`` and ``--plot``.

- the suffix says what the file is;
- an input of the command is never written over, ``--force`` or not;
- a directory is never a file to write;
- an existing file is refused unless ``--force``.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from pathlib import Path


def output_problem(
    out: Path,
    inputs: Iterable[Path],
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
    for source in inputs:
        if same_file(out, source):
            return f"{option} {out}: is an input of this command ({source}); not written over"
    if out.is_dir():
        return f"{option} {out}: is a directory; give a file name"
    if out.exists() and not force:
        return f"{option} {out}: exists; use --force to write over it"
    return None


def same_file(a: Path, b: Path) -> bool:
    """``a`` and ``b`` are one file (by inode; by absolute name where one does not exist)."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.abspath(a) == os.path.abspath(b)
