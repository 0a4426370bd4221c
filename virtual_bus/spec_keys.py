"""The one check every specification reader in virtual_bus starts with: known keys only."""

from __future__ import annotations

from collections.abc import Collection, Mapping
from typing import Any

from virtual_bus.errors import SpecError


def check_keys(mapping: Any, path: str, allowed: Collection[str]) -> Mapping[str, Any]:
    """``mapping`` itself, once it is a mapping whose keys are all in ``allowed``.

    :raises SpecError: not a mapping, or an unknown key (the message lists the allowed ones).
    """
    if not isinstance(mapping, Mapping):
        raise SpecError(path, f"must be a mapping, got {type(mapping).__name__}")
    for key in mapping:
        if key not in allowed:
            raise SpecError(f"{path}.{key}", f"unknown key (allowed: {', '.join(sorted(allowed))})")
    return mapping
