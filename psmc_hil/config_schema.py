"""YAML with provenance, and the typed readers the configuration loader validates with.

The loader needs two things PyYAML does not give directly: the line of every key (so an
error can say ``configs/x.yaml:12: controller.K: must be > 0, got -5``) and a strict reading
of values (``true`` is not a number, an unknown key is an error, a duplicate key is an error).

:func:`read_document` composes the YAML node graph (``yaml.compose``), turns it into plain
Python values and records, for every dotted key path (``joints[1].node_id``), the file and
line where it was written. :func:`merge_documents` overlays one document on another (the
``base:`` mechanism), keeping each value's provenance. :class:`Section` reads one mapping of
a document with typed getters that raise :class:`~psmc_hil.errors.ConfigError` naming the
file, the line, the key path and the problem, in one line.
"""

from __future__ import annotations

import difflib
import math
import os.path
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import yaml
from yaml.constructor import SafeConstructor
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

from psmc_hil.errors import ConfigError
from psmc_hil.input_file import InputFileError, read_regular_file

T = TypeVar("T")


class _Required:
    """Marker type of :data:`REQUIRED`."""

    def __repr__(self) -> str:
        return "REQUIRED"


REQUIRED = _Required()
"""Default value meaning "the key must be present"."""


@dataclass(frozen=True)
class Where:
    """Where a value was written.

    :param file: the file as shown to the user (the path as given, normalised).
    :param line: 1-based line, or ``None`` when not known.
    :param directory: the directory relative paths written there are resolved against.
    """

    file: str
    line: int | None
    directory: Path


@dataclass
class Document:
    """Plain values of a YAML file plus the provenance of every key path.

    :param value: the top-level value (``dict`` / ``list`` / scalars, as YAML built them).
    :param where: dotted key path → where it was written; ``""`` is the document itself.
    """

    value: Any
    where: dict[str, Where] = field(default_factory=dict)

    @property
    def origin(self) -> Where:
        """Where the document itself comes from (file, no line)."""
        return self.where[""]

    def locate(self, path: str) -> Where:
        """Provenance of ``path``, or of its nearest ancestor that has one."""
        probe = path
        while probe not in self.where:
            probe = parent_path(probe)
        return self.where[probe]

    def error(self, path: str, problem: str) -> ConfigError:
        """A one-line :class:`ConfigError` for ``path``, located as precisely as known."""
        return located_error(self.locate(path), path, problem)


def located_error(where: Where, path: str, problem: str) -> ConfigError:
    """Format the one-line message ``file:line: key.path: problem``.

    Newlines inside ``problem`` (e.g. from PyYAML) are folded so the message stays one line.
    """
    place = where.file if where.line is None else f"{where.file}:{where.line}"
    text = " ".join(problem.split())
    return ConfigError(f"{place}: {path}: {text}" if path else f"{place}: {text}")


def parent_path(path: str) -> str:
    """``joints[1].node_id`` → ``joints[1]`` → ``joints`` → ``""``."""
    if path.endswith("]"):
        return path[: path.rindex("[")]
    return path.rpartition(".")[0]


def child_path(path: str, key: str | int) -> str:
    """The dotted path of a mapping key or list index below ``path``."""
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


def display_name(path: Path | str) -> str:
    """How a file is named in messages: as given, with ``..`` and ``.`` folded away."""
    return os.path.normpath(str(path))


def read_document(path: Path, shown_as: str) -> Document:
    """Read and compose one YAML file into a :class:`Document`.

    :param path: the file to read.
    :param shown_as: its name in messages.
    :raises ConfigError: file missing, unreadable or not a regular file, not UTF-8, not YAML,
        empty, several documents, or a duplicate key.
    """
    origin = Where(shown_as, None, path.parent)
    try:
        raw = read_regular_file(path)
    except InputFileError as exc:
        raise located_error(origin, "", f"cannot read the file: {exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise located_error(origin, "", f"not UTF-8 text (byte {exc.start})") from None
    return parse_document(text, origin)


def parse_document(text: str, origin: Where) -> Document:
    """Compose YAML ``text`` into a :class:`Document` whose provenance points at ``origin``.

    :raises ConfigError: not YAML, empty, several documents, a non-string or duplicate key,
        or a tag the safe loader does not know.
    """
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except RecursionError:
        raise located_error(origin, "", "nested too deeply to be a configuration") from None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = None if mark is None else mark.line + 1
        problem = ", ".join(part for part in (exc.context, exc.problem) if part) or "malformed"
        raise located_error(_at(origin, line), "", f"not valid YAML: {problem}") from None
    except yaml.YAMLError as exc:
        raise located_error(origin, "", f"not valid YAML: {exc}") from None
    if root is None:
        raise located_error(origin, "", "the file is empty (expected a mapping of sections)")
    document = Document(value=None, where={"": origin})
    try:
        document.value = _Builder(document, origin).plain(root, "")
    except RecursionError:
        raise located_error(origin, "", "nested too deeply to be a configuration") from None
    return document


def _at(origin: Where, line: int | None) -> Where:
    return Where(origin.file, line, origin.directory)


_MERGE_TAG = "tag:yaml.org,2002:merge"

_MAX_VALUES = 20_000
"""Most values (after alias expansion) a configuration may hold."""


class _Builder:
    """Turns a composed node graph into plain values, recording each key's line."""

    def __init__(self, document: Document, origin: Where) -> None:
        self._document = document
        self._origin = origin
        self._constructor = SafeConstructor()
        self._budget = _MAX_VALUES

    def plain(self, node: Node, path: str) -> Any:
        self._budget -= 1
        if self._budget < 0:  # aliases can expand a small file exponentially ("billion laughs")
            raise self._fail(node, path, f"more than {_MAX_VALUES} values: not a configuration")
        if isinstance(node, MappingNode):
            return self._mapping(node, path)
        if isinstance(node, SequenceNode):
            items = []
            for index, item in enumerate(node.value):
                item_path = child_path(path, index)
                self._record(item_path, item)
                items.append(self.plain(item, item_path))
            return items
        return self._scalar(node, path)

    def _mapping(self, node: MappingNode, path: str) -> dict[str, Any]:
        explicit = sum(1 for key_node, _ in node.value if key_node.tag != _MERGE_TAG)
        try:
            self._constructor.flatten_mapping(node)  # YAML merge keys (<<: *anchor)
        except yaml.MarkedYAMLError as exc:
            raise self._fail(node, path, exc.problem or "bad merge key") from None
        # flatten_mapping puts the merged pairs first (in the order that lets the first
        # merged mapping win), then the keys written here: those override what was merged,
        # and only a key written twice here is a duplicate.
        merged = len(node.value) - explicit
        result: dict[str, Any] = {}
        written: set[str] = set()
        for position, (key_node, value_node) in enumerate(node.value):
            key = self._scalar(key_node, path) if isinstance(key_node, ScalarNode) else None
            if not isinstance(key, str):
                raise self._fail(key_node, path, "keys must be plain strings")
            key_path = child_path(path, key)
            if key in written:
                first = self._document.where[key_path].line
                raise self._fail(
                    key_node, key_path, f"duplicate key (first written on line {first})"
                )
            if position >= merged:
                written.add(key)
            if key in result:  # overriding a merged value: forget its provenance below
                for stale in [p for p in self._document.where if _is_below(p, key_path)]:
                    del self._document.where[stale]
            self._record(key_path, key_node)
            result[key] = self.plain(value_node, key_path)
        return result

    def _scalar(self, node: Node, path: str) -> Any:
        try:
            return self._constructor.construct_object(node, deep=True)
        except yaml.MarkedYAMLError as exc:
            raise self._fail(node, path, f"not valid YAML: {exc.problem}") from None
        except ValueError as exc:  # e.g. an impossible !!timestamp
            raise self._fail(node, path, f"not valid YAML: {exc}") from None

    def _record(self, path: str, node: Node) -> None:
        self._document.where[path] = _at(self._origin, node.start_mark.line + 1)

    def _fail(self, node: Node, path: str, problem: str) -> ConfigError:
        return located_error(_at(self._origin, node.start_mark.line + 1), path, problem)


def merge_documents(base: Document, overlay: Document) -> Document:
    """Overlay ``overlay`` on ``base``: mappings merge key by key, anything else is replaced.

    Every path keeps the provenance of the document its value came from.
    """
    where = dict(base.where)
    where[""] = overlay.where[""]
    value = _merge(base.value, overlay.value, "", where, overlay.where)
    return Document(value=value, where=where)


def _merge(
    base: Any, over: Any, path: str, where: dict[str, Where], over_where: dict[str, Where]
) -> Any:
    if isinstance(base, dict) and isinstance(over, dict):
        merged = dict(base)
        for key, value in over.items():
            key_path = child_path(path, key)
            merged[key] = _merge(base.get(key), value, key_path, where, over_where)
            where[key_path] = over_where[key_path]
        return merged
    # Replaced wholesale: forget the base's provenance below this path, take the overlay's.
    for stale in [p for p in where if _is_below(p, path)]:
        del where[stale]
    where.update({p: w for p, w in over_where.items() if _is_below(p, path)})
    return over


def _is_below(candidate: str, path: str) -> bool:
    if not path:
        return candidate != ""
    return candidate.startswith(path) and candidate[len(path) : len(path) + 1] in (".", "[")


def describe(value: Any) -> str:
    """A value as a message shows it: YAML spelling plus its kind when that is the point."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return f"the boolean {'true' if value else 'false'}"
    if isinstance(value, str):
        return f"the string {value!r}"
    if isinstance(value, Mapping):
        return "a mapping"
    if isinstance(value, list | tuple):
        return f"a list of {len(value)}"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, int) and value.bit_length() > 64:
        return f"an integer of about 10^{int(value.bit_length() * math.log10(2))}"
    return str(value)


def _bound_text(gt: float | None, ge: float | None, lt: float | None, le: float | None) -> str:
    if (gt is not None or ge is not None) and (lt is not None or le is not None):
        left = f"({gt:g}" if gt is not None else f"[{ge:g}"
        right = f"{lt:g})" if lt is not None else f"{le:g}]"
        return f"in {left}, {right}"
    parts = [
        f"{op} {bound:g}"
        for op, bound in ((">", gt), (">=", ge), ("<", lt), ("<=", le))
        if bound is not None
    ]
    return " and ".join(parts)


class Section:
    """Typed, strict reading of one mapping of a :class:`Document`.

    The set of allowed keys is given up front, so an unknown key (usually a typo) is the
    first error reported, with a "did you mean" suggestion and the allowed keys.
    Every getter raises :class:`ConfigError` located at the key it reads.
    """

    def __init__(
        self,
        document: Document,
        path: str,
        value: Any,
        allowed: Iterable[str] | None,
        *,
        unknown: str = "unknown key",
    ) -> None:
        """:param allowed: the keys allowed here; ``None``: any (checked elsewhere).
        :param unknown: how the error for a key that is not allowed begins.
        :raises ConfigError: ``value`` is not a mapping, or has a key not allowed.
        """
        self.document = document
        self.path = path
        if not isinstance(value, Mapping):
            what = "the top level" if not path else "this section"
            raise document.error(path, f"{what} must be a mapping, got {describe(value)}")
        self.value: Mapping[str, Any] = value
        self.allowed = tuple(value if allowed is None else allowed)
        for key in value:
            if key not in self.allowed:
                raise self.unknown_key(key, unknown)

    def unknown_key(self, key: str, reason: str = "unknown key") -> ConfigError:
        """The error for a key that is not allowed here."""
        hint = difflib.get_close_matches(key, self.allowed, n=1)
        suggestion = f" (did you mean {hint[0]!r}?)" if hint else ""
        allowed = ", ".join(sorted(self.allowed)) or "none"
        return self.error(key, f"{reason}{suggestion}; allowed: {allowed}")

    def key_path(self, key: str) -> str:
        """Dotted path of ``key`` in this section."""
        return child_path(self.path, key)

    def error(self, key: str | None, problem: str) -> ConfigError:
        """A located error for ``key`` (``None``: the section itself)."""
        path = self.path if key is None else self.key_path(key)
        return self.document.error(path, problem)

    def has(self, key: str) -> bool:
        """Whether ``key`` is written (even as null)."""
        return key in self.value

    def raw(self, key: str, default: Any = REQUIRED) -> Any:
        """The value of ``key`` unconverted; ``default`` when absent.

        :raises ConfigError: absent and required.
        """
        if key in self.value:
            return self.value[key]
        if default is REQUIRED:
            raise self.error(
                key, "missing required key" if self.path else "missing required section"
            )
        return default

    def sub(
        self, key: str, allowed: Iterable[str], default: Mapping[str, Any] | None = None
    ) -> Section:
        """The nested mapping ``key`` as a :class:`Section` (absent: ``default`` or required)."""
        value = self.raw(key, REQUIRED if default is None else default)
        if value is None and default is not None:
            value = default
        return Section(self.document, self.key_path(key), value, allowed)

    def string(self, key: str, default: Any = REQUIRED, *, nullable: bool = False) -> Any:
        """A non-empty string."""
        value = self.raw(key, default)
        if value is None and nullable:
            return None
        if not isinstance(value, str) or not value:
            raise self.error(key, f"must be a non-empty string, got {describe(value)}")
        return value

    def choice(self, key: str, choices: Sequence[str], default: Any = REQUIRED) -> str:
        """One of ``choices`` (strings)."""
        value = self.raw(key, default)
        if value not in choices or not isinstance(value, str):
            options = " | ".join(choices)
            hint = (
                difflib.get_close_matches(str(value), choices, n=1)
                if isinstance(value, str)
                else []
            )
            suggestion = f" (did you mean {hint[0]!r}?)" if hint else ""
            raise self.error(key, f"must be one of {options}, got {describe(value)}{suggestion}")
        return value

    def boolean(self, key: str, default: Any = REQUIRED) -> bool:
        """``true`` or ``false`` (numbers are not booleans)."""
        value = self.raw(key, default)
        if not isinstance(value, bool):
            raise self.error(key, f"must be true or false, got {describe(value)}")
        return value

    def number(
        self,
        key: str,
        default: Any = REQUIRED,
        *,
        gt: float | None = None,
        ge: float | None = None,
        lt: float | None = None,
        le: float | None = None,
        nullable: bool = False,
    ) -> Any:
        """A finite real number (ints accepted, booleans not), optionally bounded."""
        value = self.raw(key, default)
        if value is None and nullable:
            return None
        return check_number(self.document, self.key_path(key), value, gt=gt, ge=ge, lt=lt, le=le)

    def integer(
        self,
        key: str,
        default: Any = REQUIRED,
        *,
        ge: int | None = None,
        le: int | None = None,
        nullable: bool = False,
    ) -> Any:
        """An integer (booleans and floats are not), optionally bounded."""
        value = self.raw(key, default)
        if value is None and nullable:
            return None
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(key, f"must be an integer, got {describe(value)}")
        if (ge is not None and value < ge) or (le is not None and value > le):
            bounds = _bound_text(None, ge, None, le)
            raise self.error(key, f"must be {bounds}, got {describe(value)}")
        return value

    def point(self, key: str, default: Any = REQUIRED) -> tuple[float, float]:
        """A 2-vector ``[x, y]`` of finite numbers (m unless stated otherwise)."""
        value = self.raw(key, default)
        return check_point(self.document, self.key_path(key), value)

    def items(self, key: str, default: Any = REQUIRED, *, min_items: int = 0) -> list[Any]:
        """A list (``default`` when absent), of at least ``min_items`` entries."""
        value = self.raw(key, default)
        if not isinstance(value, list):
            raise self.error(key, f"must be a list, got {describe(value)}")
        if len(value) < min_items:
            raise self.error(
                key, f"must have at least {min_items} entr{'y' if min_items == 1 else 'ies'}"
            )
        return value


def check_number(
    document: Document,
    path: str,
    value: Any,
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
) -> float:
    """``value`` as a float if it is a finite, bounded real number (bool excluded)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise document.error(path, f"must be a number, got {describe(value)}{_number_hint(value)}")
    number = finite_float(value)
    if number is None:
        raise document.error(path, f"must be finite, got {describe(value)}")
    low_bad = (gt is not None and not number > gt) or (ge is not None and not number >= ge)
    high_bad = (lt is not None and not number < lt) or (le is not None and not number <= le)
    if low_bad or high_bad:
        bounds = _bound_text(gt, ge, lt, le)
        raise document.error(path, f"must be {bounds}, got {describe(value)}")
    return number


def finite_float(value: int | float) -> float | None:
    """``value`` as a float, or ``None`` when that is not finite (an int beyond 1.8e308 too)."""
    try:
        number = float(value)
    except OverflowError:
        return None
    return number if math.isfinite(number) else None


def _number_hint(value: Any) -> str:
    """Why a string that looks like a number is one: YAML 1.1 reads ``1e-6`` as text."""
    if not isinstance(value, str):
        return ""
    try:
        float(value)
    except ValueError:
        return ""
    return " (YAML reads an exponent without a decimal point as text: write e.g. 1.0e-6)"


def check_point(document: Document, path: str, value: Any) -> tuple[float, float]:
    """``value`` as ``(x, y)`` if it is a list of two finite numbers."""
    if not isinstance(value, list) or len(value) != 2:
        raise document.error(path, f"must be a list [x, y] of two numbers, got {describe(value)}")
    x = check_number(document, child_path(path, 0), value[0])
    y = check_number(document, child_path(path, 1), value[1])
    return (x, y)
