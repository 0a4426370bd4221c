"""``--set KEY=VALUE``: configuration overrides by dotted path (DESIGN.md "Scripting and sweeps").

A key is a dotted path into the configuration, a list item by its index as a number
(``joints.0.torque_limit``); the value is parsed as YAML (``3``, ``1e5``, ``true``, ``null``,
``[0.01, 0]``). :meth:`psmc_hil.config_model.Config.with_overrides` applies them to the resolved
configuration and validates the result like a file, so a bad value is reported as the loader
reports it (``joints[0].torque_limit: must be > 0, got -1``).
"""

from __future__ import annotations

import argparse
from collections.abc import Iterable, Mapping
from typing import Any

import yaml

from psmc_hil.config_schema import Where, child_path, describe, located_error
from psmc_hil.errors import ConfigError

#: One override: (dotted key as written, value parsed from YAML).
Override = tuple[str, Any]


def add_override_argument(parser: argparse.ArgumentParser) -> None:
    """Add the repeatable ``--set KEY=VALUE`` option (``args.set``: list of strings)."""
    parser.add_argument(
        "--set",
        action="append",
        default=argparse.SUPPRESS,  # an attribute only when given (see cli.add_run_arguments)
        metavar="KEY=VALUE",
        help="override a configuration key by dotted path, e.g. controller.K=50000 or "
        "joints.0.torque_limit=20 (VALUE is YAML; repeatable; validated like the file)",
    )


def parse_assignment(text: str) -> Override:
    """``"controller.K=5.0e+4"`` → ``("controller.K", 50000.0)`` (YAML 1.1, read as the file
    is: ``5e4`` is text there).

    :raises ConfigError: no ``=``, an empty key or path element, or a value that is not YAML.
    """
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError(f"--set {text}: expected KEY=VALUE, e.g. controller.K=50000")
    if any(not part for part in key.split(".")):
        raise ConfigError(f"--set {text}: {key!r} is not a dotted key path")
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError as exc:
        problem = " ".join(str(exc).split())
        raise ConfigError(f"--set {text}: the value is not YAML: {problem}") from None
    return key, value


def parse_assignments(texts: Iterable[str]) -> list[Override]:
    """:func:`parse_assignment` of each."""
    return [parse_assignment(text) for text in texts]


def normalise(overrides: Mapping[str, Any] | Iterable[Override] | None) -> list[Override]:
    """Overrides given as a mapping ``{key: value}`` or as pairs, as a list of pairs."""
    if overrides is None:
        return []
    if isinstance(overrides, Mapping):
        return [(str(k), v) for k, v in overrides.items()]
    return [(str(k), v) for k, v in overrides]


def apply_overrides(mapping: dict[str, Any], overrides: Iterable[Override], where: Where) -> None:
    """Set each dotted key of ``overrides`` in the plain configuration ``mapping``, in order.

    A missing mapping key is created (the validation then names it if it is not a key of
    the configuration); a list item must exist.

    :raises ConfigError: a path through a value that is not a mapping or a list, or a list
        index that is not a number or out of range (located at ``where``).
    """
    for key, value in overrides:
        _set(mapping, key.split("."), value, where)


def _set(mapping: dict[str, Any], parts: list[str], value: Any, where: Where) -> None:
    node: Any = mapping
    path = ""
    for k, part in enumerate(parts):
        last = k == len(parts) - 1
        if isinstance(node, list):
            if not part.isdigit():
                raise located_error(where, path, f"is a list: index it by number, not {part!r}")
            index = int(part)
            if index >= len(node):
                raise located_error(
                    where, child_path(path, index), f"no such item ({path} has {len(node)})"
                )
            path = child_path(path, index)
            if last:
                node[index] = value
            else:
                node = node[index]
        elif isinstance(node, dict):
            path = child_path(path, part)
            if last:
                node[part] = value
            else:
                if node.get(part) is None:
                    node[part] = {}
                node = node[part]
        else:
            raise located_error(
                where, path, f"is {describe(node)}, it has no key {'.'.join(parts[k:])!r}"
            )
