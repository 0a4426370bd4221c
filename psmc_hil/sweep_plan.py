"""The points of a sweep: ``--grid KEY=V1,V2,...`` (× ``--seeds N``), each validated up front.

Every point's configuration is built and validated before any run starts, so an unknown key,
a value of the wrong type or out of range is one ``ConfigError`` line (exit 2) naming the key
as ``--set`` and the configuration file do. A point travels to a worker as its resolved YAML
(``Config.resolved_yaml()``) and nothing else.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from psmc_hil.config import load_config
from psmc_hil.errors import ConfigError
from psmc_hil.overrides import Override


@dataclass(frozen=True)
class Axis:
    """One ``--grid``: the dotted key and its values (parsed as YAML)."""

    key: str
    values: tuple[Any, ...]


@dataclass(frozen=True)
class Point:
    """One run of a sweep.

    :param run: its name (``0007``), also the stem of its log ``runs/0007.mcap``.
    :param settings: (swept key, value) of this point, in ``--grid`` order.
    :param seed: its ``scenario.seed``.
    :param config_yaml: the resolved, validated configuration of the run.
    :param log_frames: log the CAN frames (not ``--no-frames``).
    """

    run: str
    settings: tuple[Override, ...]
    seed: int
    config_yaml: str
    log_frames: bool = True


def parse_grid(text: str) -> Axis:
    """``"controller.H=0.00375,0.2"`` → Axis; commas inside ``[]``/``{}``/quotes do not split.

    :raises ConfigError: no ``=``, no key, or no value (an empty grid), or a value not YAML.
    """
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key or any(not part for part in key.split(".")):
        raise ConfigError(f"--grid {text}: expected KEY=V1,V2,..., e.g. controller.H=0.05,0.2")
    pieces = [piece.strip() for piece in _split_top_level(raw)]
    if not any(pieces) or any(not piece for piece in pieces):
        raise ConfigError(f"--grid {text}: empty grid value (give V1,V2,...)")
    values = []
    for piece in pieces:
        try:
            values.append(yaml.safe_load(piece))
        except yaml.YAMLError as exc:
            raise ConfigError(
                f"--grid {text}: {piece!r} is not YAML: {' '.join(str(exc).split())}"
            ) from None
    return Axis(key, tuple(values))


def _split_top_level(text: str) -> list[str]:
    parts, depth, quote, start = [], 0, "", 0
    for i, ch in enumerate(text):
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    parts.append(text[start:])
    return parts


def build_points(
    config_path: Path,
    axes: Sequence[Axis],
    *,
    seeds: int = 1,
    duration: float | None = None,
    log_frames: bool = True,
) -> list[Point]:
    """Every point of the grid × seeds (the last ``--grid`` varies fastest, then the seed).

    Seeds are the configuration's ``scenario.seed`` and the next ``seeds - 1`` integers.

    :raises ConfigError: no grid, a key swept twice, fewer than one seed, or a point whose
        configuration does not validate (the line names the key).
    """
    if not axes:
        raise ConfigError("give at least one --grid KEY=V1,V2,...")
    keys = [axis.key for axis in axes]
    twice = sorted({k for k in keys if keys.count(k) > 1})
    if twice:
        raise ConfigError(f"--grid {twice[0]}: swept twice; give its values in one --grid")
    if seeds < 1:
        raise ConfigError(f"--seeds must be >= 1, got {seeds}")
    base = load_config(config_path, virtual=True)
    first_seed = base.scenario.seed
    combos = list(itertools.product(*(axis.values for axis in axes)))
    width = max(4, len(str(len(combos) * seeds - 1)))
    points: list[Point] = []
    for values in combos:
        settings = tuple(zip(keys, values, strict=True))
        for seed in range(first_seed, first_seed + seeds):
            config = base.with_overrides(duration=duration, seed=seed, settings=settings)
            name = f"{len(points):0{width}d}"
            points.append(Point(name, settings, seed, config.resolved_yaml(), log_frames))
    return points
