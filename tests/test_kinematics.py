"""Tests of psmc_hil.kinematics: Jacobians against finite differences, IK/FK round trips,
the error paths, and the default geometry's fitness for the paper's figure-eight."""

from __future__ import annotations

import hashlib
import itertools
import math
import random
import re
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from psmc_hil.errors import (
    NonFiniteInputError,
    ParameterError,
    SingularPoseError,
    UnreachablePoseError,
)
from psmc_hil.kinematics import (
    PAPER_CENTER,
    PAPER_FIVE_BAR,
    FiveBar,
    FiveBarGeometry,
    Serial2Link,
)

FIVE_BAR = FiveBar(PAPER_FIVE_BAR)
CX, CY = PAPER_CENTER
BOX = st.tuples(
    st.floats(CX - 0.25, CX + 0.25), st.floats(CY - 0.15, CY + 0.15)
)  # the figure-eight's bounding box
ANGLE = st.floats(-math.pi, math.pi)


def figure_eight(n: int) -> list[tuple[float, float]]:
    """The figure-eight of Section IV (A_x = 0.25 m, A_y = 0.15 m) about PAPER_CENTER."""
    return [
        (CX + 0.25 * math.sin(2 * math.pi * k / n), CY + 0.15 * math.sin(4 * math.pi * k / n))
        for k in range(n)
    ]


def numeric_jacobian(
    fk: Callable[[tuple[float, float]], tuple[float, float]],
    q: tuple[float, float],
    eps: float = 1e-6,
) -> np.ndarray:
    cols = []
    for i in range(2):
        dq = [0.0, 0.0]
        dq[i] = eps
        plus = fk((q[0] + dq[0], q[1] + dq[1]))
        minus = fk((q[0] - dq[0], q[1] - dq[1]))
        cols.append([(plus[k] - minus[k]) / (2 * eps) for k in range(2)])
    return np.array(cols).T


def elbows_outward_tip_above(geometry: FiveBarGeometry, q: tuple[float, float]) -> bool:
    """The working mode, checked from first principles (not with the module's formulas)."""
    kin = FiveBar(geometry)
    px, py = kin.forward(q)
    d = geometry.base_separation
    bases = ((-d / 2, 0.0), (d / 2, 0.0))
    elbows = [
        (bases[i][0] + geometry.proximal[i] * math.cos(q[i]), geometry.proximal[i] * math.sin(q[i]))
        for i in range(2)
    ]

    def cross(o: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    left_out = cross(bases[0], (px, py), elbows[0]) > 0.0
    right_out = cross(bases[1], (px, py), elbows[1]) < 0.0
    tip_above = cross(elbows[0], elbows[1], (px, py)) > 0.0
    return left_out and right_out and tip_above


# ---------------------------------------------------------------- five-bar


@settings(max_examples=150, deadline=None)
@given(BOX)
def test_five_bar_jacobian_equals_finite_differences(p: tuple[float, float]) -> None:
    q = FIVE_BAR.inverse(p)
    analytic = np.array(FIVE_BAR.jacobian(q))
    numeric = numeric_jacobian(FIVE_BAR.forward, q)
    assert np.allclose(analytic, numeric, rtol=0.0, atol=1e-7)


@settings(max_examples=100, deadline=None)
@given(BOX, st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0)))
def test_five_bar_rate_terms_equal_derivative_of_jacobian(
    p: tuple[float, float], qd: tuple[float, float]
) -> None:
    q = FIVE_BAR.inverse(p)
    _, _, rate = FIVE_BAR.forward_jacobian_and_rate(q)
    eps = 1e-6
    j_plus = np.array(FIVE_BAR.jacobian((q[0] + eps * qd[0], q[1] + eps * qd[1])))
    j_minus = np.array(FIVE_BAR.jacobian((q[0] - eps * qd[0], q[1] - eps * qd[1])))
    numeric = (j_plus - j_minus) / (2 * eps) @ np.array(qd)
    monomials = np.array([qd[0] * qd[0], qd[0] * qd[1], qd[1] * qd[1]])
    analytic = np.array(rate) @ monomials
    assert np.allclose(analytic, numeric, rtol=0.0, atol=1e-6 * (1.0 + np.abs(numeric).max()))


def test_forward_and_jacobian_agree_with_separate_calls() -> None:
    for p in figure_eight(50):
        q = FIVE_BAR.inverse(p)
        pos, jac = FIVE_BAR.forward_and_jacobian(q)
        pos3, jac3, _ = FIVE_BAR.forward_jacobian_and_rate(q)
        assert pos == pytest.approx(FIVE_BAR.forward(q), abs=1e-15)
        assert pos3 == pytest.approx(pos, abs=1e-15)
        assert jac == FIVE_BAR.jacobian(q)
        assert np.allclose(jac3, jac, rtol=0.0, atol=1e-15)


@settings(max_examples=200, deadline=None)
@given(
    st.floats(math.pi / 2, 1.3 * math.pi),
    st.floats(-0.3 * math.pi, math.pi / 2),
    ANGLE,
    st.floats(-3.0, 3.0),
)
def test_forward_jacobian_and_singularity_is_bit_identical_to_separate_calls(
    q0: float, q1: float, s0: float, s1: float
) -> None:
    cases: list[tuple[FiveBar | Serial2Link, tuple[float, float]]] = [
        (FiveBar(PAPER_FIVE_BAR, singular_threshold=1e-9), (q0, q1)),
        (Serial2Link(0.3, 0.25, singular_threshold=1e-9), (s0, s1)),
    ]
    for kin, q in cases:
        try:
            expected = (*kin.forward_and_jacobian(q), kin.singularity(q))
        except (UnreachablePoseError, SingularPoseError) as err:
            with pytest.raises(type(err), match=re.escape(str(err))):
                kin.forward_jacobian_and_singularity(q)
            continue
        assert kin.forward_jacobian_and_singularity(q) == expected


def test_forward_jacobian_and_singularity_errors() -> None:
    with pytest.raises(NonFiniteInputError):
        FIVE_BAR.forward_jacobian_and_singularity((math.nan, 0.0))
    with pytest.raises(NonFiniteInputError):
        Serial2Link(0.3, 0.25).forward_jacobian_and_singularity((0.0, math.inf))
    with pytest.raises(SingularPoseError):
        Serial2Link(0.3, 0.25).forward_jacobian_and_singularity((0.4, 0.0))  # stretched
    wide = FiveBar(FiveBarGeometry(0.5, (0.3, 0.3), (0.3, 0.3)))
    with pytest.raises(UnreachablePoseError):
        wide.forward_jacobian_and_singularity((math.pi, 0.0))


@settings(max_examples=200, deadline=None)
@given(st.floats(math.pi / 2, 1.3 * math.pi), st.floats(-0.3 * math.pi, math.pi / 2))
def test_five_bar_inverse_of_forward_is_identity(q0: float, q1: float) -> None:
    q = (q0, q1)
    try:
        measure = FIVE_BAR.singularity(q)
    except UnreachablePoseError:
        assume(False)
    assume(measure > 0.1 and elbows_outward_tip_above(PAPER_FIVE_BAR, q))
    back = FIVE_BAR.inverse(FIVE_BAR.forward(q))
    assert back == pytest.approx(q, abs=1e-9)


def test_five_bar_forward_of_inverse_on_figure_eight() -> None:
    for p in figure_eight(2000):
        q = FIVE_BAR.inverse(p)
        assert elbows_outward_tip_above(PAPER_FIVE_BAR, q)
        assert FIVE_BAR.forward(q) == pytest.approx(p, abs=1e-12)


def test_five_bar_inverse_is_continuous_on_figure_eight() -> None:
    qs = [FIVE_BAR.inverse(p) for p in figure_eight(2000)]
    steps = [max(abs(a[0] - b[0]), abs(a[1] - b[1])) for a, b in itertools.pairwise(qs)]
    assert max(steps) < 0.01  # rad per 1/2000 of the figure: no wrap-around


@settings(max_examples=100, deadline=None)
@given(BOX)
def test_five_bar_singularity_is_inverse_condition_number(p: tuple[float, float]) -> None:
    q = FIVE_BAR.inverse(p)
    sv = np.linalg.svd(np.array(FIVE_BAR.jacobian(q)), compute_uv=False)
    assert FIVE_BAR.singularity(q) == pytest.approx(sv[1] / sv[0], rel=1e-9)


def test_paper_geometry_suits_the_figure_eight() -> None:
    """Well conditioned and ≤ 30 N·m per joint for 40 N at the tip in any direction."""
    worst_measure = 1.0
    worst_torque = 0.0
    for p in figure_eight(1000):
        q = FIVE_BAR.inverse(p)
        sv = np.linalg.svd(np.array(FIVE_BAR.jacobian(q)), compute_uv=False)
        worst_measure = min(worst_measure, sv[1] / sv[0])
        worst_torque = max(worst_torque, 40.0 * sv[0])  # max over |f| = 40 N of ‖Jᵀf‖₂
    assert worst_measure > 0.7
    assert worst_torque < 30.0
    # Section III-E: F = 40 N must overcome the joint friction (about 10 N·m per joint):
    # the tip force that drives both joints against it, for either sign pattern.
    worst_friction_force = 0.0
    for p in figure_eight(1000):
        jt = np.array(FIVE_BAR.jacobian(FIVE_BAR.inverse(p))).T
        for tau in ((10.0, 10.0), (10.0, -10.0)):
            force = float(np.linalg.norm(np.linalg.solve(jt, np.array(tau))))
            worst_friction_force = max(worst_friction_force, force)
    assert worst_friction_force < 30.0
    # 20 % beyond the figure's box is still reachable and well conditioned.
    for sx in (-1.2, 1.2):
        for sy in (-1.2, 1.2):
            assert FIVE_BAR.singularity(FIVE_BAR.inverse((CX + 0.25 * sx, CY + 0.15 * sy))) > 0.5


def test_five_bar_unreachable_poses_raise() -> None:
    with pytest.raises(UnreachablePoseError):
        FIVE_BAR.inverse((0.0, 2.0))  # farther than proximal + distal from both motors
    with pytest.raises(UnreachablePoseError):
        FIVE_BAR.inverse((0.0, -0.3))  # elbows outward would put the tip below the elbows
    with pytest.raises(UnreachablePoseError):
        FIVE_BAR.inverse((-PAPER_FIVE_BAR.base_separation / 2, 0.0))  # on a motor axis
    wide = FiveBar(FiveBarGeometry(0.5, (0.3, 0.3), (0.3, 0.3)))
    for call in (wide.forward, wide.jacobian, wide.forward_and_jacobian, wide.singularity):
        with pytest.raises(UnreachablePoseError):
            call((math.pi, 0.0))  # elbows 1.1 m apart, distal links reach 0.6 m


def test_five_bar_type1_singularity_raises() -> None:
    # Left arm fully stretched towards the tip: proximal and distal link aligned (c0 = 0).
    reach = PAPER_FIVE_BAR.proximal[0] + PAPER_FIVE_BAR.distal[0]
    theta = math.radians(80.0)
    p = (-PAPER_FIVE_BAR.base_separation / 2 + reach * math.cos(theta), reach * math.sin(theta))
    with pytest.raises(SingularPoseError):
        FIVE_BAR.inverse(p)
    right = FiveBar(PAPER_FIVE_BAR, singular_threshold=1e-9)
    q1 = right.inverse((p[0], p[1] - 1e-3))[1]  # right joint of a nearby pose
    q = (theta, q1)
    assert FIVE_BAR.singularity(q) < 0.05
    with pytest.raises(SingularPoseError):
        FIVE_BAR.jacobian(q)
    with pytest.raises(SingularPoseError):
        FIVE_BAR.forward_and_jacobian(q)
    with pytest.raises(SingularPoseError):
        FIVE_BAR.forward_jacobian_and_rate(q)


def test_five_bar_type2_singularity_raises() -> None:
    # Symmetric pose with the elbows exactly distal0 + distal1 apart: distal links collinear.
    geometry = FiveBarGeometry(0.5, (0.3, 0.3), (0.3, 0.3))
    kin = FiveBar(geometry)
    theta = math.acos(1.0 / 6.0)  # 0.5 + 2 · 0.3 cos θ = 0.6
    q = (math.pi - theta, theta)
    assert kin.singularity(q) < 1e-6
    assert kin.forward(q) == pytest.approx((0.0, 0.3 * math.sin(theta)), abs=1e-6)
    with pytest.raises(SingularPoseError):
        kin.forward_and_jacobian(q)


def test_threshold_is_the_boundary() -> None:
    q = FIVE_BAR.inverse(PAPER_CENTER)
    measure = FIVE_BAR.singularity(q)
    FiveBar(PAPER_FIVE_BAR, singular_threshold=measure * 0.999).jacobian(q)
    with pytest.raises(SingularPoseError):
        FiveBar(PAPER_FIVE_BAR, singular_threshold=measure * 1.001).jacobian(q)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_five_bar_non_finite_input_raises(bad: float) -> None:
    for call in (
        FIVE_BAR.forward,
        FIVE_BAR.jacobian,
        FIVE_BAR.forward_and_jacobian,
        FIVE_BAR.forward_jacobian_and_rate,
        FIVE_BAR.singularity,
    ):
        with pytest.raises(NonFiniteInputError):
            call((bad, 1.0))
        with pytest.raises(NonFiniteInputError):
            call((2.0, bad))
    with pytest.raises(NonFiniteInputError):
        FIVE_BAR.inverse((bad, 0.4))


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"base_separation": 0.0}, "base_separation"),
        ({"base_separation": math.nan}, "base_separation"),
        ({"proximal": (0.3, -0.1)}, "proximal[1]"),
        ({"distal": (math.inf, 0.5)}, "distal[0]"),
        ({"proximal": (0.3,)}, "proximal"),
        ({"base_separation": 4.0}, "never close"),
    ],
)
def test_geometry_validation(kwargs: dict[str, object], name: str) -> None:
    base: dict[str, object] = {
        "base_separation": 0.30,
        "proximal": (0.60, 0.60),
        "distal": (0.90, 0.90),
    }
    base.update(kwargs)
    with pytest.raises(ParameterError, match=re.escape(name)):
        FiveBarGeometry(**base)  # type: ignore[arg-type]


@pytest.mark.parametrize("threshold", [0.0, 1.0, -0.1, math.nan])
def test_threshold_validation(threshold: float) -> None:
    with pytest.raises(ParameterError, match="singular_threshold"):
        FiveBar(PAPER_FIVE_BAR, singular_threshold=threshold)
    with pytest.raises(ParameterError, match="singular_threshold"):
        Serial2Link(0.3, 0.2, singular_threshold=threshold)


def test_asymmetric_geometry_round_trip() -> None:
    geometry = FiveBarGeometry(0.12, (0.30, 0.36), (0.50, 0.58))
    kin = FiveBar(geometry)
    for p in [(-0.1, 0.5), (0.0, 0.45), (0.15, 0.6), (0.05, 0.7)]:
        q = kin.inverse(p)
        assert kin.forward(q) == pytest.approx(p, abs=1e-12)
        assert np.allclose(kin.jacobian(q), numeric_jacobian(kin.forward, q), atol=1e-7)


# ---------------------------------------------------------------- serial 2-link

SERIAL_UP = Serial2Link(0.5, 0.4, elbow="up")
SERIAL_DOWN = Serial2Link(0.5, 0.4, elbow="down")


@settings(max_examples=150, deadline=None)
@given(ANGLE, st.floats(0.5, math.pi - 0.5), st.booleans())
def test_serial_jacobian_and_round_trip(q0: float, elbow: float, up: bool) -> None:
    kin = SERIAL_UP if up else SERIAL_DOWN
    q = (q0, -elbow if up else elbow)
    assert np.allclose(kin.jacobian(q), numeric_jacobian(kin.forward, q), rtol=0.0, atol=1e-7)
    back = kin.inverse(kin.forward(q))
    assert math.remainder(back[0] - q[0], math.tau) == pytest.approx(0.0, abs=1e-9)
    assert back[1] == pytest.approx(q[1], abs=1e-9)
    sv = np.linalg.svd(np.array(kin.jacobian(q)), compute_uv=False)
    assert kin.singularity(q) == pytest.approx(sv[1] / sv[0], rel=1e-9)


def test_serial_forward_of_inverse_and_elbow_side() -> None:
    for x, y in [(0.5, 0.2), (-0.3, 0.4), (0.1, -0.6), (0.7, 0.0)]:
        up = SERIAL_UP.inverse((x, y))
        down = SERIAL_DOWN.inverse((x, y))
        assert SERIAL_UP.forward(up) == pytest.approx((x, y), abs=1e-12)
        assert SERIAL_DOWN.forward(down) == pytest.approx((x, y), abs=1e-12)
        assert up[1] < 0.0 < down[1]
        # "up": elbow counter-clockwise of the ray shoulder → tip.
        ex, ey = 0.5 * math.cos(up[0]), 0.5 * math.sin(up[0])
        assert x * ey - y * ex > 0.0


def test_serial_errors() -> None:
    with pytest.raises(UnreachablePoseError):
        SERIAL_UP.inverse((1.0, 0.0))  # beyond l1 + l2
    with pytest.raises(UnreachablePoseError):
        SERIAL_UP.inverse((0.05, 0.0))  # inside |l1 − l2|
    with pytest.raises(SingularPoseError):
        Serial2Link(0.5, 0.25).inverse((0.75, 0.0))  # stretched: q1 = 0 exactly
    with pytest.raises(SingularPoseError):
        SERIAL_UP.jacobian((0.3, 0.0))
    with pytest.raises(SingularPoseError):
        SERIAL_UP.forward_and_jacobian((0.3, math.pi))
    assert SERIAL_UP.singularity((0.3, 0.0)) < 1e-12
    for bad in (math.nan, math.inf):
        for call in (
            SERIAL_UP.forward,
            SERIAL_UP.jacobian,
            SERIAL_UP.singularity,
            SERIAL_UP.inverse,
        ):
            with pytest.raises(NonFiniteInputError):
                call((bad, 0.5))
    with pytest.raises(ParameterError, match="elbow"):
        Serial2Link(0.5, 0.4, elbow="sideways")
    with pytest.raises(ParameterError, match="l2"):
        Serial2Link(0.5, 0.0)


#: SHA-256 of every output of :func:`_outputs_digest`, taken from the kinematics before the
#: closure solve of ``forward_jacobian_and_singularity`` was folded into ``_solve`` (issue 15):
#: the loop's and the plant's values, to the bit.
OUTPUTS_SHA256 = "62ce93cfaf1987ac111cead0f41175d0037845934cdaa80fffd1fdac4ceae375"


def _outputs_digest() -> str:
    rng = random.Random(15)
    digest = hashlib.sha256()
    pi = math.pi

    def box(lo0: float, hi0: float, lo1: float, hi1: float) -> Callable[[], tuple[float, float]]:
        return lambda: (rng.uniform(lo0, hi0), rng.uniform(lo1, hi1))

    kinematics: list[tuple[FiveBar | Serial2Link, Callable[[], tuple[float, float]]]] = [
        (FiveBar(PAPER_FIVE_BAR, 1e-9), box(pi / 2, 1.3 * pi, -0.3 * pi, pi / 2)),
        (FIVE_BAR, box(-pi, 2 * pi, -pi, 2 * pi)),
        (FiveBar(FiveBarGeometry(0.5, (0.3, 0.3), (0.3, 0.3))), box(-pi, pi, -pi, pi)),
        (Serial2Link(0.3, 0.25, singular_threshold=1e-9), box(-4.0, 4.0, -3.0, 3.0)),
        (Serial2Link(0.3, 0.25), box(-4.0, 4.0, -0.5, 0.5)),
    ]
    for _ in range(1000):
        for kin, draw in kinematics:
            q = draw()
            calls: list[Callable[[tuple[float, float]], object]] = [
                kin.forward, kin.forward_and_jacobian, kin.forward_jacobian_and_singularity,
                kin.singularity,
            ]
            if isinstance(kin, FiveBar):
                calls.append(kin.forward_jacobian_and_rate)
            for call in calls:
                try:
                    digest.update(repr(call(q)).encode())
                except (UnreachablePoseError, SingularPoseError) as err:
                    digest.update(f"{type(err).__name__}: {err}".encode())
    return digest.hexdigest()


def test_outputs_are_bit_identical_to_the_pinned_ones() -> None:
    assert _outputs_digest() == OUTPUTS_SHA256
