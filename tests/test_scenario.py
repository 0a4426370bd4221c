"""Jumps of the commanded position (the paper's higher-level controller failure)."""

from __future__ import annotations

import pytest

from psmc_hil.errors import ParameterError
from psmc_hil.scenario import Jump, JumpingTrajectory


class _Line:
    def position(self, t: float) -> tuple[float, ...]:
        return (0.1 * t, 0.0)


def test_jump_offsets_position_from_its_time_on() -> None:
    traj = JumpingTrajectory(_Line(), [Jump(2.0, (0.0, 0.05)), Jump(1.0, (0.01, 0.0))])
    assert traj.position(0.5) == (0.05, 0.0)
    assert traj.position(1.5) == pytest.approx((0.16, 0.0))
    assert traj.position(2.0) == pytest.approx((0.21, 0.05))


def test_mixed_dimensions_are_refused() -> None:
    with pytest.raises(ParameterError):
        JumpingTrajectory(_Line(), [Jump(1.0, (0.0,)), Jump(2.0, (0.0, 1.0))])
