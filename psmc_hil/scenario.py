"""Scenario events that belong to the gateway: jumps of the commanded position (pure).

A jump is the paper's "software failure in the higher-level controller": from time t on, the
desired position is offset by a fixed vector. The loop takes the desired velocity as the
backward time difference of the desired position of consecutive cycles, as in the paper
(Section IV), so it spikes for one cycle.
The hardware-side events (power cut, contact, faults) belong to the virtual rig.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

from psmc_hil.errors import ParameterError


class Positional(Protocol):
    """A trajectory that gives p_d(t)."""

    def position(self, t: float) -> tuple[float, ...]: ...


@dataclass(frozen=True, slots=True)
class Jump:
    """From ``t`` (s, experiment time) on, p_d is offset by ``offset`` (m)."""

    t: float
    offset: tuple[float, ...]


class JumpingTrajectory:
    """A trajectory with jumps added: p_d(t) = base(t) + Σ offsets of the jumps with t_j ≤ t."""

    def __init__(self, base: Positional, jumps: Sequence[Jump]) -> None:
        dims = {len(j.offset) for j in jumps}
        if len(dims) > 1:
            raise ParameterError("jump offsets must all have the same dimension")
        self._base = base
        self._jumps = tuple(sorted(jumps, key=lambda j: j.t))

    def position(self, t: float) -> tuple[float, ...]:
        """p_d(t), m."""
        p = self._base.position(t)
        for jump in self._jumps:
            if jump.t > t:
                break
            p = tuple(a + b for a, b in zip(p, jump.offset, strict=True))
        return p
