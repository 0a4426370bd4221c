"""Tests of psmc_hil.trajectory: the figure-eight of Section IV, hold and step."""

from __future__ import annotations

import math
import re

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from psmc_hil.errors import NonFiniteInputError, ParameterError
from psmc_hil.trajectory import FigureEight, Hold, Step, Trajectory

PROPERTY = settings(max_examples=150, deadline=None)


def reals(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def paper_formula(
    t: float, Ax: float, Ay: float, lam: float, cx: float, cy: float
) -> tuple[float, float]:
    """Section IV's p_d(t), written out piece by piece, plus the centre point."""
    if t < -lam / 8:
        x, y = -Ax / 2, -Ay
    elif t < 0:
        x, y = Ax / 2 * math.sin(4 * math.pi * t / lam), Ay * math.sin(4 * math.pi * t / lam)
    elif t < lam:
        x, y = Ax * math.sin(2 * math.pi * t / lam), Ay * math.sin(4 * math.pi * t / lam)
    elif t < 9 * lam / 8:
        s = math.sin(4 * math.pi * (t - lam) / lam)
        x, y = Ax / 2 * s, Ay * s
    else:
        x, y = Ax / 2, Ay
    return cx + x, cy + y


figure_eights = st.builds(
    FigureEight,
    Ax=reals(0.0, 1.0),
    Ay=reals(0.0, 1.0),
    Lambda=reals(0.1, 20.0),
    center=st.tuples(reals(-1.0, 1.0), reals(-1.0, 1.0)),
)


def test_defaults_are_the_paper_values_with_lambda_six_seconds() -> None:
    fig = FigureEight()
    assert (fig.Ax, fig.Ay, fig.Lambda, fig.center) == (0.25, 0.15, 6.0, (0.0, 0.0))
    assert fig.boundaries == (-0.75, 0.0, 6.0, 6.75)
    assert "6 s" in (FigureEight.__doc__ or "")


def test_known_points_of_the_figure() -> None:
    fig = FigureEight(center=(0.1, -0.4))
    assert fig.position(-10.0) == pytest.approx((0.1 - 0.125, -0.4 - 0.15))
    assert fig.position(-0.75) == pytest.approx((0.1 - 0.125, -0.4 - 0.15))
    assert fig.position(0.0) == pytest.approx((0.1, -0.4))
    assert fig.position(1.5) == pytest.approx((0.1 + 0.25, -0.4), abs=1e-15)  # t = Λ/4
    assert fig.position(3.0) == pytest.approx((0.1, -0.4), abs=1e-15)  # t = Λ/2, the crossing
    assert fig.position(6.0) == pytest.approx((0.1, -0.4), abs=1e-15)
    assert fig.position(6.75) == pytest.approx((0.1 + 0.125, -0.4 + 0.15))
    assert fig.position(100.0) == pytest.approx((0.1 + 0.125, -0.4 + 0.15))


@PROPERTY
@given(fig=figure_eights, u=reals(-0.5, 1.5))
def test_figure_eight_matches_the_paper_formula(fig: FigureEight, u: float) -> None:
    t = u * fig.Lambda
    expected = paper_formula(t, fig.Ax, fig.Ay, fig.Lambda, *fig.center)
    assert fig.position(t) == pytest.approx(expected, rel=1e-14, abs=1e-15)


@pytest.mark.parametrize("which", range(4))
@pytest.mark.parametrize("offset", [-0.01, -0.001, -1e-9, 0.0, 1e-9, 0.001, 0.01])
def test_figure_eight_matches_the_paper_formula_around_each_boundary(
    which: int, offset: float
) -> None:
    fig = FigureEight(center=(0.05, 0.3))
    t = fig.boundaries[which] + offset * fig.Lambda
    expected = paper_formula(t, fig.Ax, fig.Ay, fig.Lambda, *fig.center)
    assert fig.position(t) == pytest.approx(expected, rel=1e-14, abs=1e-15)


@PROPERTY
@given(fig=figure_eights, which=st.integers(0, 3))
def test_figure_eight_is_continuous_with_continuous_velocity_at_each_boundary(
    fig: FigureEight, which: int
) -> None:
    b = fig.boundaries[which]
    h = 1e-6 * fig.Lambda
    speed_bound = 4.0 * math.pi * (fig.Ax + fig.Ay) / fig.Lambda  # max |dp/dt| of the figure
    left, at, right = fig.position(b - h), fig.position(b), fig.position(b + h)
    for i in range(2):
        assert abs(at[i] - left[i]) <= 1.01 * speed_bound * h + 1e-15 * (1.0 + abs(at[i]))
        assert abs(right[i] - at[i]) <= 1.01 * speed_bound * h + 1e-15 * (1.0 + abs(at[i]))
        # C¹: one-sided slopes agree to O(h) (curvature bound (4π/Λ)² (Ax + Ay)).
        slope_left = (at[i] - left[i]) / h
        slope_right = (right[i] - at[i]) / h
        accel_bound = (4.0 * math.pi / fig.Lambda) ** 2 * (fig.Ax + fig.Ay)
        rounding = 8e-16 * (1.0 + abs(fig.center[i]) + fig.Ax + fig.Ay) / h
        assert abs(slope_right - slope_left) <= 1.01 * accel_bound * h + 2.0 * rounding


@PROPERTY
@given(
    trajectory=st.one_of(
        figure_eights,
        st.builds(Hold, st.tuples(reals(-1, 1), reals(-1, 1))),
        st.builds(
            Step,
            st.tuples(reals(-1, 1), reals(-1, 1)),
            st.tuples(reals(-1, 1), reals(-1, 1)),
            reals(-1, 8),
        ),
    ),
    t=reals(-2.0, 10.0),
    T=reals(1e-4, 1e-2),
)
def test_sample_gives_position_and_backward_difference_velocity(
    trajectory: Trajectory, t: float, T: float
) -> None:
    p_d, v_d = trajectory.sample(t, T)
    assert p_d == trajectory.position(t)
    before = trajectory.position(t - T)
    assert v_d == tuple((x - x0) / T for x, x0 in zip(p_d, before, strict=True))


def test_sample_velocity_of_the_figure_approximates_its_derivative() -> None:
    fig = FigureEight()
    T = 0.001
    t = 1.0
    _, v_d = fig.sample(t, T)
    exact = (
        fig.Ax * 2 * math.pi / fig.Lambda * math.cos(2 * math.pi * t / fig.Lambda),
        fig.Ay * 4 * math.pi / fig.Lambda * math.cos(4 * math.pi * t / fig.Lambda),
    )
    assert v_d == pytest.approx(exact, abs=1e-3)


def test_hold_is_constant_with_zero_velocity() -> None:
    hold = Hold([0.2, -0.1])
    assert hold.position(-5.0) == hold.position(123.0) == (0.2, -0.1)
    assert hold.sample(1.0, 0.001) == ((0.2, -0.1), (0.0, 0.0))


def test_step_jumps_at_t_step_and_its_velocity_spikes_for_one_sample() -> None:
    step = Step((0.0, 0.1), (0.05, -0.1), t_step=2.0)
    T = 0.001
    assert step.position(2.0 - 1e-9) == (0.0, 0.1)
    assert step.position(2.0) == (0.05, -0.1)
    p_d, v_d = step.sample(2.0, T)
    assert p_d == (0.05, -0.1)
    assert v_d == pytest.approx((50.0, -200.0))
    assert step.sample(2.0 + T, T)[1] == (0.0, 0.0)
    assert step.sample(2.0 - T, T)[1] == (0.0, 0.0)


@pytest.mark.parametrize(
    ("build", "message"),
    [
        (lambda: FigureEight(Lambda=0.0), "Lambda must be > 0, got 0.0"),
        (lambda: FigureEight(Lambda=-6.0), "Lambda must be > 0"),
        (lambda: FigureEight(Lambda=math.nan), "Lambda must be finite"),
        (lambda: FigureEight(Ax=-0.25), "Ax must be >= 0, got -0.25"),
        (lambda: FigureEight(Ay=math.inf), "Ay must be finite"),
        (lambda: FigureEight(Ax="0.25"), "Ax must be a real number"),  # type: ignore[arg-type]
        (lambda: FigureEight(center=(0.0, 0.0, 0.0)), "center must have 2 entries, got 3"),
        (lambda: FigureEight(center=(0.0, math.nan)), "center[1] must be finite"),
        (lambda: Hold([]), "point must have at least one entry"),
        (lambda: Hold([0.0, math.inf]), "point[1] must be finite"),
        (lambda: Hold(0.5), "point must be a sequence of numbers"),  # type: ignore[arg-type]
        (lambda: Step((0.0, 0.0), (1.0,), 1.0), "after must have 2 entries, got 1"),
        (lambda: Step((0.0,), (1.0,), math.nan), "t_step must be finite"),
        (lambda: FigureEight().sample(1.0, 0.0), "T must be a finite number > 0, got 0.0"),
        (lambda: Hold([0.0]).sample(1.0, -0.001), "T must be a finite number > 0"),
        (lambda: Hold([0.0]).sample(1.0, math.inf), "T must be a finite number > 0"),
    ],
)
def test_bad_parameters_raise_parameter_error_naming_them(build: object, message: str) -> None:
    with pytest.raises(ParameterError, match=re.escape(message)):
        build()  # type: ignore[operator]


@pytest.mark.parametrize(
    "trajectory", [FigureEight(), Hold([0.0, 0.0]), Step((0.0,), (1.0,), 0.0)], ids=repr
)
@pytest.mark.parametrize("t", [math.nan, math.inf, -math.inf])
def test_non_finite_time_raises(trajectory: Trajectory, t: float) -> None:
    with pytest.raises(NonFiniteInputError, match="t is"):
        trajectory.position(t)
    with pytest.raises(NonFiniteInputError, match="t is"):
        trajectory.sample(t, 0.001)
