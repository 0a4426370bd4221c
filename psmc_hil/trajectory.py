"""Desired trajectories p_d(t) and the desired velocity by backward difference (pure).

:class:`FigureEight` is the trajectory of Section IV of the paper, :class:`Hold` a fixed
point and :class:`Step` a jump of the desired position (the paper's "software failure in
the higher-level controller", Section III-E). Each gives ``position(t)`` and
``sample(t, T) -> (p_d, v_d)`` with v_d(t) = (p_d(t) − p_d(t − T)) / T, the time
difference the paper uses for v_d. No I/O, no clock, no globals; t is experiment time
in s, positions are in m.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from numbers import Real

from psmc_hil.errors import NonFiniteInputError, ParameterError

__all__ = ["FigureEight", "Hold", "Step", "Trajectory"]

Point = tuple[float, ...]


def _finite_real(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ParameterError(f"{name} must be a real number, got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise ParameterError(f"{name} must be finite, got {number!r}")
    return number


def _point(name: str, value: Sequence[float], dims: int | None = None) -> Point:
    try:
        entries = tuple(value)
    except TypeError:
        raise ParameterError(f"{name} must be a sequence of numbers, got {value!r}") from None
    if not entries:
        raise ParameterError(f"{name} must have at least one entry")
    if dims is not None and len(entries) != dims:
        raise ParameterError(f"{name} must have {dims} entries, got {len(entries)}")
    return tuple(_finite_real(f"{name}[{i}]", x) for i, x in enumerate(entries))


def _check_time(t: float) -> None:
    if not math.isfinite(t):
        raise NonFiniteInputError(f"t is {t!r}")


class Trajectory(ABC):
    """A desired position p_d(t) with its backward-difference velocity."""

    __slots__ = ()

    @abstractmethod
    def position(self, t: float) -> Point:
        """p_d(t), m.

        :param t: experiment time, s
        :raises NonFiniteInputError: t is NaN or infinite
        """

    def sample(self, t: float, T: float) -> tuple[Point, Point]:
        """p_d(t) and v_d(t) = (p_d(t) − p_d(t − T)) / T, as in Section IV of the paper.

        :param t: experiment time, s
        :param T: sampling period, s, > 0
        :returns: (p_d in m, v_d in m/s)
        :raises NonFiniteInputError: t is NaN or infinite
        :raises ParameterError: T is not a finite number > 0
        """
        if not (isinstance(T, Real) and 0.0 < T < math.inf):
            raise ParameterError(f"T must be a finite number > 0, got {T!r}")
        current = self.position(t)
        previous = self.position(t - T)
        return current, tuple([(x - x0) / T for x, x0 in zip(current, previous, strict=True)])


class FigureEight(Trajectory):
    """The figure-eight of Section IV, offset by a centre point.

    Relative to ``center`` (the paper's coordinates are relative to the workspace centre):

    - t < −Λ/8:        −[A_x/2, A_y]
    - −Λ/8 ≤ t < 0:    [A_x/2, A_y] sin(4πt/Λ)
    - 0 ≤ t < Λ:       [A_x sin(2πt/Λ), A_y sin(4πt/Λ)]
    - Λ ≤ t < 9Λ/8:    [A_x/2, A_y] sin(4π(t − Λ)/Λ)
    - 9Λ/8 ≤ t:        [A_x/2, A_y]

    Λ defaults to 6 s, not the 3 s printed in the paper: the paper's torque cut from
    0.3Λ = 1.8 s to 0.7Λ = 4.2 s and its "resting state (after t = 7 sec)" (9Λ/8 = 6.75 s)
    both need Λ = 6 s.

    :param Ax: x amplitude A_x, m, >= 0
    :param Ay: y amplitude A_y, m, >= 0
    :param Lambda: period Λ of the figure, s, > 0
    :param center: the point (x, y) the figure is centred on, m
    :raises ParameterError: a parameter is not finite or out of its domain
    """

    __slots__ = ("Ax", "Ay", "Lambda", "center")

    def __init__(
        self,
        Ax: float = 0.25,
        Ay: float = 0.15,
        Lambda: float = 6.0,
        center: Sequence[float] = (0.0, 0.0),
    ) -> None:
        self.Ax = _finite_real("Ax", Ax)
        self.Ay = _finite_real("Ay", Ay)
        self.Lambda = _finite_real("Lambda", Lambda)
        if self.Ax < 0.0:
            raise ParameterError(f"Ax must be >= 0, got {self.Ax!r}")
        if self.Ay < 0.0:
            raise ParameterError(f"Ay must be >= 0, got {self.Ay!r}")
        if not self.Lambda > 0.0:
            raise ParameterError(f"Lambda must be > 0, got {self.Lambda!r}")
        self.center: Point = _point("center", center, dims=2)

    @property
    def boundaries(self) -> tuple[float, float, float, float]:
        """The times where the formula changes piece: −Λ/8, 0, Λ, 9Λ/8, s."""
        lam = self.Lambda
        return (-lam / 8.0, 0.0, lam, 9.0 * lam / 8.0)

    def position(self, t: float) -> Point:
        _check_time(t)
        lam = self.Lambda
        cx, cy = self.center
        half_ax = self.Ax / 2.0
        ay = self.Ay
        if t < -lam / 8.0:
            return (cx - half_ax, cy - ay)
        if t < 0.0:
            s = math.sin(4.0 * math.pi * t / lam)
            return (cx + half_ax * s, cy + ay * s)
        if t < lam:
            return (
                cx + self.Ax * math.sin(2.0 * math.pi * t / lam),
                cy + ay * math.sin(4.0 * math.pi * t / lam),
            )
        if t < 9.0 * lam / 8.0:
            s = math.sin(4.0 * math.pi * (t - lam) / lam)
            return (cx + half_ax * s, cy + ay * s)
        return (cx + half_ax, cy + ay)

    def __repr__(self) -> str:
        return (
            f"FigureEight(Ax={self.Ax!r}, Ay={self.Ay!r}, Lambda={self.Lambda!r}, "
            f"center={self.center!r})"
        )


class Hold(Trajectory):
    """A fixed desired position.

    :param point: p_d, m (any dimension >= 1)
    :raises ParameterError: the point is empty or has a non-finite entry
    """

    __slots__ = ("point",)

    def __init__(self, point: Sequence[float]) -> None:
        self.point: Point = _point("point", point)

    def position(self, t: float) -> Point:
        _check_time(t)
        return self.point

    def __repr__(self) -> str:
        return f"Hold({self.point!r})"


class Step(Trajectory):
    """A jump of the desired position at ``t_step``: ``before`` for t < t_step, else ``after``.

    With v_d by backward difference, v_d spikes to (after − before)/T for the one sample
    whose window contains t_step, as a higher-level controller's failure would produce.

    :param before: p_d before the jump, m
    :param after: p_d from t_step on, m (same dimension)
    :param t_step: time of the jump, s
    :raises ParameterError: a point is empty, non-finite or of another dimension, or
        t_step is not finite
    """

    __slots__ = ("after", "before", "t_step")

    def __init__(self, before: Sequence[float], after: Sequence[float], t_step: float) -> None:
        self.before: Point = _point("before", before)
        self.after: Point = _point("after", after, dims=len(self.before))
        self.t_step = _finite_real("t_step", t_step)

    def position(self, t: float) -> Point:
        _check_time(t)
        return self.before if t < self.t_step else self.after

    def __repr__(self) -> str:
        return f"Step({self.before!r}, {self.after!r}, t_step={self.t_step!r})"
