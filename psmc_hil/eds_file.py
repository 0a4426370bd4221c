"""Checking an EDS file before anything is sent: readable, an EDS, and holding the objects used.

canopen's ``import_od`` reads an EDS by name; on a binary file it raises
``UnicodeDecodeError``, on an empty one it returns an empty dictionary, on text that is no
EDS a ``configparser`` error. :func:`read_eds` turns each into :class:`EdsError` with the
reason in a few words, checks that the objects the user of the file needs are described,
and returns what the configuration check reads from it (:class:`EdsFacts`).
"""

from __future__ import annotations

import configparser
import hashlib
import locale
import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import canopen
from canopen import objectdictionary as od

from psmc_hil.input_file import InputFileError, read_regular_file

RATED_TORQUE_INDEX = 0x6076
"""CiA 402 motor rated torque, mN·m."""
MAX_TORQUE_INDEX = 0x6072
"""CiA 402 max torque, ‰ of rated (UNSIGNED16)."""


_DEVICE_INFO = re.compile(rb"^\s*\[DeviceInfo\]", re.MULTILINE | re.IGNORECASE)


class EdsError(ValueError):
    """An EDS cannot be used; ``str()`` says why in a few words (the caller names the key)."""


@dataclass(frozen=True)
class EdsFacts:
    """What an EDS says about the torque objects.

    :param rated_torque_mNm: the default of 0x6076, mN·m, or ``None`` when it gives none
        (> 0 only).
    :param max_torque_high: the HighLimit of 0x6072, ‰, or ``None`` when it gives none.
    """

    rated_torque_mNm: int | None
    max_torque_high: int | None


def read_eds(path: Path, required: Iterable[int]) -> EdsFacts:
    """Read ``path`` as canopen will, and check that it describes every index of ``required``.

    :raises EdsError: not a regular readable file, not an EDS canopen can read, or an
        object of ``required`` is missing.
    """
    try:
        data = read_regular_file(path)
    except InputFileError as exc:
        raise EdsError(f"cannot read the file: {exc}") from None
    if not data.strip():
        raise EdsError("the file is empty, not an EDS")
    encoding = locale.getpreferredencoding(False)  # what canopen's open() decodes with
    try:
        data.decode(encoding)
    except (UnicodeDecodeError, LookupError) as exc:
        where = f" at byte {exc.start}" if isinstance(exc, UnicodeDecodeError) else ""
        raise EdsError(f"not an EDS: not {encoding} text{where}") from None
    if not _DEVICE_INFO.search(data):
        raise EdsError("not an EDS: no [DeviceInfo] section (mandatory, CiA 306)")
    digest = hashlib.sha256(data).digest()
    if digest not in _PARSED:
        _PARSED[digest] = _parse(path)
    indices, facts = _PARSED[digest]
    missing = [index for index in required if index not in indices]
    if missing:
        shown = ", ".join(f"0x{index:04X}" for index in missing[:6])
        more = f" and {len(missing) - 6} more" if len(missing) > 6 else ""
        raise EdsError(f"not the EDS of a CiA 402 drive: no object {shown}{more}")
    return facts


_PARSED: dict[bytes, tuple[frozenset[int], EdsFacts]] = {}
"""SHA-256 of an EDS's bytes → what canopen read from it (parsing takes tens of ms, and a
configuration is loaded several times: file, overrides, the rig)."""


def _parse(path: Path) -> tuple[frozenset[int], EdsFacts]:
    """The object indices and :class:`EdsFacts` of an EDS canopen reads."""
    try:
        dictionary = canopen.import_od(str(path), 1)
    except (
        OSError,
        ValueError,
        KeyError,
        IndexError,
        TypeError,
        configparser.Error,
        canopen.ObjectDictionaryError,
    ) as exc:
        reason = " ".join(str(exc).split()) or type(exc).__name__
        raise EdsError(f"not an EDS canopen can read: {reason}") from None
    facts = EdsFacts(
        rated_torque_mNm=_positive_default(dictionary, RATED_TORQUE_INDEX),
        max_torque_high=_high_limit(dictionary, MAX_TORQUE_INDEX),
    )
    return frozenset(dictionary.indices), facts


def _variable(dictionary: od.ObjectDictionary, index: int) -> od.ODVariable | None:
    if index not in dictionary:
        return None
    entry = dictionary[index]
    return entry if isinstance(entry, od.ODVariable) else None


def _positive_default(dictionary: od.ObjectDictionary, index: int) -> int | None:
    entry = _variable(dictionary, index)
    value = None if entry is None else entry.default
    return value if isinstance(value, int) and value > 0 else None


def _high_limit(dictionary: od.ObjectDictionary, index: int) -> int | None:
    entry = _variable(dictionary, index)
    value = None if entry is None else entry.max
    return value if isinstance(value, int) else None
