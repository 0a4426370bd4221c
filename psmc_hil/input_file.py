"""Reading an input file (a configuration, an EDS) that must be a regular file.

``Path.read_bytes`` on a FIFO blocks until a writer appears, on ``/dev/zero`` it never ends,
on a directory it fails with a message that names no cause. :func:`read_regular_file` opens
without blocking, refuses anything but a regular file of a sane size, then reads it.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

MAX_INPUT_BYTES = 16 * 1024 * 1024
"""Largest input file read, bytes: far above any configuration or EDS (the shipped EDS is 30 kB)."""


class InputFileError(OSError):
    """The file cannot be used as an input; ``str()`` is the reason in a few words."""


def read_regular_file(path: Path) -> bytes:
    """The bytes of ``path`` if it is a regular file of at most :data:`MAX_INPUT_BYTES`.

    :raises InputFileError: missing, unreadable, not a regular file (FIFO, device,
        directory, socket) or too large; ``str()`` says which.
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise InputFileError(exc.strerror or str(exc)) from None
    except ValueError as exc:  # e.g. a NUL byte in the name
        raise InputFileError(str(exc)) from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise InputFileError(f"not a regular file ({_kind(info.st_mode)})")
        if info.st_size > MAX_INPUT_BYTES:
            raise InputFileError(
                f"{info.st_size} bytes is too large (at most {MAX_INPUT_BYTES} bytes)"
            )
        chunks = []
        remaining = MAX_INPUT_BYTES + 1
        while remaining > 0:
            chunk = os.read(fd, min(remaining, 1 << 20))
            if not chunk:
                break
            chunks.append(chunk)
            remaining -= len(chunk)
    except InputFileError:
        raise
    except OSError as exc:
        raise InputFileError(exc.strerror or str(exc)) from None
    finally:
        os.close(fd)
    data = b"".join(chunks)
    if len(data) > MAX_INPUT_BYTES:
        raise InputFileError(f"grew beyond {MAX_INPUT_BYTES} bytes while being read")
    return data


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISCHR(mode):
        return "a character device"
    if stat.S_ISBLK(mode):
        return "a block device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a plain file"
