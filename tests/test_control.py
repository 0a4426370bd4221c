"""Tests of psmc_hil.control against the paper's equations (18, 20, 23-31) and Theorem 1."""

from __future__ import annotations

import dataclasses
import math
import random
import re
from collections.abc import Sequence

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from psmc_hil.control import (
    AllowableSet,
    Intersection,
    JointTorqueBox,
    NormBall,
    Psmc,
    PsmcOutput,
    PsmcParams,
    PsmcState,
)
from psmc_hil.errors import NonFiniteInputError, ParameterError

PROPERTY = settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
SEQUENCES = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# Table I, setting C (T = 1 ms).
SETTING_C = PsmcParams(K=80000.0, B=300.0, L=0.0, H=0.2, T=0.001)


def norm(x: Sequence[float]) -> float:
    return math.hypot(*x)


def transpose_times(J: Sequence[Sequence[float]], x: Sequence[float]) -> tuple[float, ...]:
    """Jᵀ x, accurately (fsum), as the reference for the law's own product."""
    m = len(J[0])
    return tuple(math.fsum(J[i][j] * x[i] for i in range(len(J))) for j in range(m))


def abs_transpose_times(J: Sequence[Sequence[float]], x: Sequence[float]) -> tuple[float, ...]:
    """|J|ᵀ |x|: the scale of the rounding error of Jᵀ x."""
    m = len(J[0])
    return tuple(math.fsum(abs(J[i][j] * x[i]) for i in range(len(J))) for j in range(m))


# ---------------------------------------------------------------- strategies


def reals(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


params_st = st.builds(
    PsmcParams,
    K=reals(1.0, 1e6),
    B=st.one_of(st.just(0.0), reals(0.0, 1e5)),
    L=st.one_of(st.just(0.0), reals(0.0, 1e6)),
    H=st.one_of(st.just(0.0), reals(0.0, 2.0)),
    T=reals(1e-4, 1e-2),
)


def vectors(n: int, lo: float = -1.0, hi: float = 1.0) -> st.SearchStrategy[tuple[float, ...]]:
    return st.tuples(*[reals(lo, hi)] * n)


def matrices(n: int, m: int) -> st.SearchStrategy[tuple[tuple[float, ...], ...]]:
    return st.tuples(*[vectors(m, -3.0, 3.0)] * n)


def allowable_sets(m: int, *, unlimited: bool = True) -> st.SearchStrategy[AllowableSet | None]:
    ball = st.builds(NormBall, reals(1e-3, 1e3))
    box = st.builds(JointTorqueBox, vectors(m, 1e-3, 1e3))
    both = st.builds(Intersection, ball, box)
    options: list[st.SearchStrategy[AllowableSet | None]] = [ball, box, both]
    if unlimited:
        options.append(st.none())
    return st.one_of(*options)


@st.composite
def cases(draw: st.DrawFn, *, unlimited: bool = True, n: int | None = None) -> dict:
    """A parameter set, an allowable set, a Jacobian, a state and one step's inputs."""
    n = draw(st.integers(1, 3)) if n is None else n
    m = draw(st.integers(1, 3))
    return {
        "params": draw(params_st),
        "allowable": draw(allowable_sets(m, unlimited=unlimited)),
        "n": n,
        "J": draw(matrices(n, m)),
        "state": PsmcState(draw(vectors(n, -1e-2, 1e-2)), draw(vectors(n, -1e-3, 1e-3))),
        "p": draw(vectors(n)),
        "v": draw(vectors(n)),
        "p_d": draw(vectors(n)),
        "v_d": draw(vectors(n)),
    }


def run_case(case: dict) -> PsmcOutput:
    law = Psmc(case["params"], case["allowable"], case["n"])
    return law.step(case["state"], case["p"], case["v"], case["p_d"], case["v_d"], case["J"])


def binding_ratio(allowable: AllowableSet, f: Sequence[float], tau: Sequence[float]) -> float:
    """max over the set's constraints of (value / limit): 1 on the boundary (by hand, not κ)."""
    if isinstance(allowable, NormBall):
        return norm(f) / allowable.F
    if isinstance(allowable, JointTorqueBox):
        return max(abs(t) / lim for t, lim in zip(tau, allowable.limits, strict=True))
    assert isinstance(allowable, Intersection)
    return max(binding_ratio(member, f, tau) for member in allowable.sets)


def assert_within(allowable: AllowableSet | None, f: Sequence[float], tau: Sequence[float]) -> None:
    """Exactly within the limits, as computed in floating point (stronger than 1e-12 rel)."""
    if isinstance(allowable, NormBall):
        assert norm(f) <= allowable.F
    elif isinstance(allowable, JointTorqueBox):
        for t, lim in zip(tau, allowable.limits, strict=True):
            assert abs(t) <= lim
    elif isinstance(allowable, Intersection):
        for member in allowable.sets:
            assert_within(member, f, tau)


# ---------------------------------------------------------------- eq. 26: PID


class TextbookPid:
    """Positional discrete PID: f = L·Σ e T + K e + B (e − e_prev)/T, e_prev = 0 at start."""

    def __init__(self, K: float, B: float, L: float, T: float) -> None:
        self.K, self.B, self.L, self.T = K, B, L, T
        self.integral = 0.0
        self.previous = 0.0

    def __call__(self, error: float) -> tuple[float, float]:
        """Return (force, scale of its terms)."""
        self.integral += error * self.T
        derivative = (error - self.previous) / self.T
        self.previous = error
        terms = (self.L * self.integral, self.K * error, self.B * derivative)
        return math.fsum(terms), math.fsum(map(abs, terms))


@SEQUENCES
@given(
    n=st.integers(1, 3),
    K=reals(1.0, 1e6),
    B=reals(0.0, 1e4),
    L=reals(0.0, 1e6),
    T=reals(1e-4, 1e-2),
    seed=st.integers(0, 2**32 - 1),
)
def test_h0_and_no_limit_is_textbook_pid_eq26(
    n: int, K: float, B: float, L: float, T: float, seed: int
) -> None:
    """Eq. 26: with e = p_d − p, 26b gives ∇a(k) = T e(k), so a(k) = T Σ_{j≤k} e(j) and
    ∇²a(k)/T² = (e(k) − e(k−1))/T; 26c is then f = L T Σ e + K e + B (e(k) − e(k−1))/T.
    reset() (a = ∇a = 0) means e(−1) = 0: the derivative kick of a textbook PID at start.
    """
    rng = random.Random(seed)
    law = Psmc(PsmcParams(K=K, B=B, L=L, H=0.0, T=T), None, n)
    pids = [TextbookPid(K, B, L, T) for _ in range(n)]
    J = tuple(tuple(float(i == j) for j in range(n)) for i in range(n))
    state = law.reset()
    for _ in range(60):
        p = [rng.uniform(-1, 1) for _ in range(n)]
        p_d = [rng.uniform(-1, 1) for _ in range(n)]
        v = [rng.uniform(-5, 5) for _ in range(n)]  # with H = 0 the law ignores velocities
        v_d = [rng.uniform(-5, 5) for _ in range(n)]
        out = law.step(state, p, v, p_d, v_d, J)
        assert out.kappa == 1.0
        assert out.f == out.f_star
        for i in range(n):
            expected, scale = pids[i](p_d[i] - p[i])
            assert abs(out.f[i] - expected) <= 1e-9 * scale + 1e-300
        state = out.state


# ---------------------------------------------------------------- eq. 27 / 28


@SEQUENCES
@given(
    n=st.integers(1, 3),
    K=reals(1.0, 1e6),
    B=reals(1e-3, 1e5),
    F=reals(1e-2, 1e3),
    seed=st.integers(0, 2**32 - 1),
)
def test_l0_and_h_equal_b_over_k_is_limited_pd_eq27_and_boundary_layer_smc_eq28(
    n: int, K: float, B: float, F: float, seed: int
) -> None:
    rng = random.Random(seed)
    T = 0.001
    law = Psmc(PsmcParams(K=K, B=B, L=0.0, H=B / K, T=T), NormBall(F), n)
    J = tuple(tuple(float(i == j) for j in range(n)) for i in range(n))
    state = law.reset()
    H = B / K
    for _ in range(60):
        scale_e = 10.0 ** rng.uniform(-6, 0)  # errors from µm to m: both branches of the limit
        p = [rng.uniform(-1, 1) for _ in range(n)]
        p_d = [pi + scale_e * rng.uniform(-1, 1) for pi in p]
        v = [rng.uniform(-1, 1) for _ in range(n)]
        v_d = [vi + scale_e * rng.uniform(-1, 1) / max(H, T) for vi in v]
        out = law.step(state, p, v, p_d, v_d, J)

        pd_force = [K * (p_d[i] - p[i]) + B * (v_d[i] - v[i]) for i in range(n)]  # eq. 27a
        scale = max(sum(K * abs(p_d[i] - p[i]) + B * abs(v_d[i] - v[i]) for i in range(n)), 1.0)
        pd_norm = norm(pd_force)
        limited_pd = pd_force if pd_norm <= F else [F * x / pd_norm for x in pd_force]  # 27b
        sigma = [p_d[i] - p[i] + H * (v_d[i] - v[i]) for i in range(n)]  # eq. 28a
        s_norm = norm(sigma)
        smc = (
            [K * x for x in sigma] if s_norm <= F / K else [F * x / s_norm for x in sigma]
        )  # eq. 28b
        for i in range(n):
            assert abs(out.f_star[i] - pd_force[i]) <= 1e-9 * scale
            assert abs(out.f[i] - limited_pd[i]) <= 1e-9 * scale
            assert abs(out.f[i] - smc[i]) <= 1e-9 * scale
        state = out.state


# ---------------------------------------------------------------- eq. 23: the scalar law


def scalar_psmc_eq23(
    params: PsmcParams, F: float, a1: float, a2: float, p: float, v: float, pd: float, vd: float
) -> tuple[float, float]:
    """Eq. 23 literally, with a(k−1) = a1, a(k−2) = a2. Returns (f, a(k))."""
    K, B, L, H, T = params.K, params.B, params.L, params.H, params.T
    sigma = pd - p + H * (vd - v)  # 23a
    f_star = (
        (B + K * T + L * T * T) / (H + T) * sigma
        + L * a1
        + ((K + L * T) * H - B) / ((H + T) * T) * (a1 - a2)
    )  # 23b
    f = f_star if abs(f_star) <= F else F * math.copysign(1.0, f_star)  # 23c
    a = ((B + K * T) * a1 + B * (a1 - a2) + T * T * f) / (B + K * T + L * T * T)  # 23d
    return f, a


@SEQUENCES
@given(params=params_st, F=reals(1e-2, 1e3), seed=st.integers(0, 2**32 - 1))
def test_n1_with_norm_ball_is_the_scalar_law_eq23(params: PsmcParams, F: float, seed: int) -> None:
    rng = random.Random(seed)
    law = Psmc(params, NormBall(F), 1)
    box_law = Psmc(params, JointTorqueBox([F]), 1)  # with J = [[1]] the box is the same set
    state = box_state = law.reset()
    a1 = a2 = 0.0
    for _ in range(40):
        p, v, pd, vd = (rng.uniform(-0.1, 0.1) for _ in range(4))
        out = law.step(state, (p,), (v,), (pd,), (vd,), ((1.0,),))
        box_out = box_law.step(box_state, (p,), (v,), (pd,), (vd,), ((1.0,),))
        f, a = scalar_psmc_eq23(params, F, a1, a2, p, v, pd, vd)
        # The law is fed its own (accurate) state; eq. 23 carries its own: compare both.
        assert out.f[0] == pytest.approx(f, rel=1e-9, abs=1e-9 * F)
        assert out.state.a[0] == pytest.approx(a, rel=1e-9, abs=1e-12)
        assert box_out.f[0] == pytest.approx(out.f[0], rel=1e-15, abs=0.0)
        state, box_state = out.state, box_out.state
        a1, a2 = a, a1


# ---------------------------------------------------------------- Theorem 1 and eq. 20


def in_sgn(y: float, x: float) -> bool:
    """y ∈ sgn(x) with the set-valued signum of eq. 6."""
    if x > 0.0:
        return y == 1.0
    if x < 0.0:
        return y == -1.0
    return -1.0 <= y <= 1.0


def sat(x: float) -> float:
    """Unit saturation, eq. 8."""
    return x if abs(x) <= 1.0 else math.copysign(1.0, x)


@PROPERTY
@given(x=st.floats(allow_nan=False, allow_infinity=False))
def test_theorem1_sat_solves_the_sgn_loop(x: float) -> None:
    y = sat(x)
    assert in_sgn(y, x - y)


@PROPERTY
@given(
    x=st.one_of(reals(-3.0, 3.0), st.sampled_from([-1.0, 1.0, 0.0, 1.0 + 2**-52, -1.0 - 2**-52])),
    candidate=st.one_of(
        reals(-2.0, 2.0), st.sampled_from(["x", "sat", 1.0, -1.0, 0.0, 1.0 - 2**-53])
    ),
)
def test_theorem1_every_solution_of_the_sgn_loop_is_sat(x: float, candidate: object) -> None:
    y = x if candidate == "x" else sat(x) if candidate == "sat" else float(candidate)  # type: ignore[arg-type]
    assert in_sgn(y, x - y) == (y == sat(x))


@PROPERTY
@given(params=params_st, F=reals(1e-2, 1e3), inputs=vectors(4), a=vectors(2, -1e-2, 1e-2))
def test_scalar_force_solves_eq20_f_equals_F_sgn_of_fstar_minus_f(
    params: PsmcParams, F: float, inputs: tuple[float, ...], a: tuple[float, ...]
) -> None:
    p, v, pd, vd = inputs
    out = Psmc(params, NormBall(F), 1).step(
        PsmcState((a[0],), (a[1] * 0.1,)), (p,), (v,), (pd,), (vd,), ((1.0,),)
    )
    f_star, f = out.f_star[0], out.f[0]
    if abs(f_star) <= F:
        assert f == f_star  # sgn(0) ∋ f/F, and |f/F| <= 1
        assert in_sgn(f / F, f_star - f)
    else:
        # f = F sgn(f* − f): |f| = F up to rounding, on the side of f* − f.
        assert abs(f) == pytest.approx(F, rel=1e-14)
        assert abs(f) <= F
        assert math.copysign(1.0, f) == math.copysign(1.0, f_star - f) == math.copysign(1.0, f_star)


# ---------------------------------------------------------------- eq. 18 / 25 constraints


@PROPERTY
@given(case=cases())
def test_outputs_satisfy_the_algebraic_constraints_eq18_and_eq25(case: dict) -> None:
    out = run_case(case)
    prm: PsmcParams = case["params"]
    K, B, L, H, T = prm.K, prm.B, prm.L, prm.H, prm.T
    D = B + K * T + L * T * T
    n = case["n"]
    a0, da0 = case["state"].a, case["state"].da
    a1, da1 = out.state.a, out.state.da
    f, f_star = out.f, out.f_star
    p, v, p_d, v_d = case["p"], case["v"], case["p_d"], case["v_d"]

    # The new state is consistent: ∇a(k) = a(k) − a(k−1).
    for i in range(n):
        assert a1[i] - a0[i] == pytest.approx(da1[i], rel=1e-12, abs=1e-15 * abs(a0[i]))

    sigma = [p_d[i] - p[i] + H * (v_d[i] - v[i]) for i in range(n)]  # 18a
    dda = [da1[i] - da0[i] for i in range(n)]
    s = [sigma[i] - da1[i] / T - H * dda[i] / T**2 for i in range(n)]  # 24/25, first form
    tol_s = 1e-9 * (
        norm(sigma)
        + norm(da1) / T
        + H * (norm(da1) + norm(da0)) / T**2
        + (H + T) * (norm(f_star) + norm(f) + L * norm(a0)) / D
    ) + 1e-300  # a subnormal p can leave a subnormal residue where every scale is 0
    # eq. 25, second form: s = (H + T)/D (f* − f)
    s25 = [(H + T) / D * (f_star[i] - f[i]) for i in range(n)]
    assert norm([s[i] - s25[i] for i in range(n)]) <= tol_s

    if out.kappa == 1.0:
        assert norm(s) <= tol_s  # sliding mode: s(k) = 0
    else:
        # 18b, vector form: s(k) = λ f(k) with λ >= 0.
        ff = sum(x * x for x in f)
        if ff > 0.0:
            lam = sum(s[i] * f[i] for i in range(n)) / ff
            assert lam >= -tol_s / math.sqrt(ff)
            assert norm([s[i] - lam * f[i] for i in range(n)]) <= tol_s
        else:
            assert out.kappa == 0.0

    # 18c: f(k) = L a(k) + K ∇a(k)/T + B ∇²a(k)/T²
    tol_c = 1e-9 * (
        L * norm(a1) + K * norm(da1) / T + B * (norm(da1) + norm(da0)) / T**2 + norm(f)
    ) + 1e-300  # as tol_s: subnormal residues
    coupling = [L * a1[i] + K * da1[i] / T + B * dda[i] / T**2 for i in range(n)]
    assert norm([f[i] - coupling[i] for i in range(n)]) <= tol_c


# ---------------------------------------------------------------- eq. 30 / 31: the limits


@PROPERTY
@given(case=cases(unlimited=False))
def test_limits_never_exceeded_f_parallel_to_fstar_kappa_maximal(case: dict) -> None:
    out = run_case(case)
    allowable: AllowableSet = case["allowable"]
    J = case["J"]
    assert 0.0 <= out.kappa <= 1.0
    # f = κ f* (eq. 31), bit for bit: f is parallel to f* and points the same way.
    assert out.f == tuple(out.kappa * x for x in out.f_star)
    # τ* = Jᵀ f*, τ = Jᵀ f (eq. 30a), to rounding.
    for tau, x in ((out.tau_star, out.f_star), (out.tau, out.f)):
        for t, ref, scale in zip(
            tau, transpose_times(J, x), abs_transpose_times(J, x), strict=True
        ):
            assert abs(t - ref) <= 1e-12 * scale
    # Limits hold exactly as computed (so also to 1e-12 relative).
    assert_within(allowable, out.f, out.tau)
    if out.kappa == 1.0:
        assert out.f == out.f_star
        assert binding_ratio(allowable, out.f_star, out.tau_star) <= 1.0
    else:
        # κ is the largest allowable scale: the binding constraint is met (to rounding).
        assert binding_ratio(allowable, out.f_star, out.tau_star) > 1.0
        assert out.kappa * binding_ratio(allowable, out.f_star, out.tau_star) == pytest.approx(
            1.0, rel=1e-12
        )


def test_joint_box_kappa_per_joint_limits() -> None:
    box = JointTorqueBox([10.0, 2.0, 5.0])
    assert box.kappa((0.0,), (5.0, -1.0, 2.0)) == 1.0
    assert box.kappa((0.0,), (20.0, -1.0, 2.0)) == 0.5
    assert box.kappa((0.0,), (20.0, -8.0, 2.0)) == 0.25  # joint 1 binds: 2/8
    assert box.contains((0.0,), (10.0, -2.0, 5.0))
    assert not box.contains((0.0,), (10.0, -2.0000001, 5.0))


def test_norm_ball_kappa() -> None:
    ball = NormBall(5.0)
    assert ball.kappa((3.0, 4.0), ()) == 1.0
    assert ball.kappa((6.0, 8.0), ()) == 0.5
    assert ball.contains((3.0, 4.0), ())
    assert not ball.contains((3.0, 4.0000001), ())


def test_intersection_kappa_is_min_and_nested_intersections_flatten() -> None:
    ball, box = NormBall(5.0), JointTorqueBox([1.0, 1.0])
    both = Intersection(ball, Intersection(box))
    assert both.sets == (ball, box)
    assert both.kappa((6.0, 8.0), (0.5, 0.5)) == 0.5  # ball binds
    assert both.kappa((3.0, 4.0), (4.0, 0.5)) == 0.25  # box binds
    assert both.kappa((3.0, 4.0), (0.5, 0.5)) == 1.0
    assert not both.contains((3.0, 4.0), (1.5, 0.0))


def test_rounding_never_pushes_a_joint_torque_over_its_limit() -> None:
    """Naive f = κ f*, τ = Jᵀ f exceeds limits by an ulp in many cases; the law never does."""
    rng = random.Random(20261213)
    naive_violations = 0
    for _ in range(2000):
        n, m = rng.choice([(2, 2), (2, 3), (3, 2)])
        limits = [rng.uniform(0.1, 50.0) for _ in range(m)]
        box = JointTorqueBox(limits)
        law = Psmc(SETTING_C, box, n)
        J = tuple(tuple(rng.uniform(-1.0, 1.0) for _ in range(m)) for _ in range(n))
        p = tuple(rng.uniform(-0.1, 0.1) for _ in range(n))
        out = law.step(law.reset(), p, (0.0,) * n, (0.0,) * n, (0.0,) * n, J)
        kappa0 = box.kappa(out.f_star, out.tau_star)
        f_naive = [kappa0 * x for x in out.f_star]
        tau_naive = [sum(J[i][j] * f_naive[i] for i in range(n)) for j in range(m)]
        if any(abs(t) > lim for t, lim in zip(tau_naive, limits, strict=True)):
            naive_violations += 1
            assert out.kappa < kappa0
        else:
            assert out.kappa == kappa0
        assert out.kappa == pytest.approx(kappa0, rel=1e-14)  # shrunk by ulps only
        for t, lim in zip(out.tau, limits, strict=True):
            assert abs(t) <= lim
    assert naive_violations > 100  # the situation the shrink step handles does occur


# ---------------------------------------------------------------- kernels and outputs


@PROPERTY
@given(case=cases(n=2))
def test_unrolled_2d_kernel_is_bit_identical_to_the_generic_kernel(case: dict) -> None:
    law = Psmc(case["params"], case["allowable"], 2)
    args = (case["state"], case["p"], case["v"], case["p_d"], case["v_d"], case["J"])
    fast = law.step(*args)
    generic = law._step_nd(*args)
    assert fast == generic
    for x, y in zip(dataclasses.astuple(fast), dataclasses.astuple(generic), strict=True):
        assert repr(x) == repr(y)  # also the sign of zeros


def test_unrolled_2d_kernel_is_bit_identical_on_generic_random_floats() -> None:
    """Hypothesis favours simple floats; rounding differences show on arbitrary ones."""
    rng = random.Random(7)
    sets = [None, NormBall(5.0), JointTorqueBox([3.0, 7.0])]
    for _ in range(1000):
        params = PsmcParams(
            K=rng.uniform(1.0, 1e5),
            B=rng.uniform(0.0, 1e3),
            L=rng.uniform(0.0, 1e5),
            H=rng.uniform(0.0, 0.5),
            T=rng.uniform(1e-4, 1e-2),
        )
        law = Psmc(params, rng.choice(sets), 2)

        def vec(scale: float) -> tuple[float, float]:
            return (rng.uniform(-scale, scale), rng.uniform(-scale, scale))

        args = (
            PsmcState(vec(1e-2), vec(1e-4)),
            vec(1.0),
            vec(1.0),
            vec(1.0),
            vec(1.0),
            (vec(2.0), vec(2.0)),
        )
        fast, generic = law.step(*args), law._step_nd(*args)
        assert dataclasses.astuple(fast) == dataclasses.astuple(generic)


def test_output_is_a_complete_frozen_dataclass() -> None:
    law = Psmc(SETTING_C, JointTorqueBox([30.0, 30.0]), 2)
    out = law.step(law.reset(), (0.0, 0.0), (0.0, 0.0), (0.1, 0.0), (0.0, 0.0), ((1, 0), (0, 1)))
    rebuilt = PsmcOutput(
        out.f_star, out.f, out.kappa, out.tau_star, out.tau, PsmcState(out.state.a, out.state.da)
    )
    assert out == rebuilt
    assert [f.name for f in dataclasses.fields(out)] == [
        "f_star",
        "f",
        "kappa",
        "tau_star",
        "tau",
        "state",
    ]
    with pytest.raises(dataclasses.FrozenInstanceError):
        out.kappa = 0.0  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        out.state.a = (0.0, 0.0)  # type: ignore[misc]


def test_reset_puts_the_proxy_on_the_measured_position() -> None:
    law = Psmc(SETTING_C, None, 3)
    state = law.reset()
    assert state == PsmcState((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    # With the proxy on p and no error, there is no force.
    out = law.step(
        state, (0.1, 0.2, 0.3), (0.0,) * 3, (0.1, 0.2, 0.3), (0.0,) * 3, np.eye(3).tolist()
    )
    assert out.f == (0.0, 0.0, 0.0)


def test_numpy_inputs_give_the_same_result_as_tuples() -> None:
    law = Psmc(SETTING_C, Intersection(NormBall(40.0), JointTorqueBox([30.0, 20.0])), 2)
    state = PsmcState((1e-4, -2e-4), (1e-6, 3e-6))
    args = ((0.1, 0.2), (0.01, -0.02), (0.12, 0.18), (0.0, 0.1), ((0.3, -0.1), (0.2, 0.4)))
    as_tuples = law.step(state, *args)
    as_arrays = law.step(state, *(np.array(x) for x in args))  # type: ignore[arg-type]
    for x, y in zip(dataclasses.astuple(as_tuples), dataclasses.astuple(as_arrays), strict=True):
        np.testing.assert_array_equal(np.array(x, dtype=object), np.array(y, dtype=object))


# ---------------------------------------------------------------- closed loop: reaching, sliding


@pytest.mark.parametrize(
    "params",
    [SETTING_C, PsmcParams(K=80000.0, B=300.0, L=100000.0, H=0.2, T=0.001)],  # settings C, D
    ids=["C", "D"],
)
def test_point_mass_reaches_sliding_surface_then_error_decays_like_exp_minus_t_over_h(
    params: PsmcParams,
) -> None:
    """Unit point mass p̈ = f, integrated exactly over each sample (force held constant)."""
    T, H = params.T, params.H
    law = Psmc(params, Intersection(NormBall(40.0), JointTorqueBox([30.0, 35.0])), 2)
    J = ((1.0, 0.0), (0.0, 1.0))
    target = (0.3, -0.2)  # 0.36 m away: far outside the linear zone F/K = 0.5 mm
    p, v = [0.0, 0.0], [0.0, 0.0]
    state = law.reset()
    kappas, errors = [], []
    for _ in range(int(2.5 / T)):
        out = law.step(state, p, v, target, (0.0, 0.0), J)
        state = out.state
        kappas.append(out.kappa)
        for i in range(2):
            p[i] += v[i] * T + 0.5 * out.f[i] * T * T
            v[i] += out.f[i] * T
        errors.append(math.hypot(target[0] - p[0], target[1] - p[1]))
    saturated = [k for k, kappa in enumerate(kappas) if kappa < 1.0]
    assert saturated and saturated[0] == 0  # starts in the reaching phase
    reach = saturated[-1] + 1  # from here on: sliding mode, s = 0 (eq. 25)
    assert reach * T < 0.5
    start, stop = reach + int(0.1 / T), reach + int(1.2 / T)
    t = np.arange(start, stop) * T
    slope = np.polyfit(t, np.log(errors[start:stop]), 1)[0]
    assert slope * H == pytest.approx(-1.0, abs=0.01)
    assert errors[-1] < 0.36 * math.exp(-1.5)  # and it did travel


# ---------------------------------------------------------------- faults: non-finite, bad args


def finite_args(n: int) -> dict:
    return {
        "p": [0.1] * n,
        "v": [0.0] * n,
        "p_d": [0.2] * n,
        "v_d": [0.0] * n,
        "J": [[float(i == j) for j in range(n)] for i in range(n)],
    }


@pytest.mark.parametrize("n", [2, 3])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize(
    ("name", "index"),
    [("p", 1), ("v", 1), ("p_d", 0), ("v_d", 1), ("J", (1, 0)), ("J", (0, 1))],
)
def test_non_finite_input_raises_naming_it_and_leaves_state_usable(
    n: int, bad: float, name: str, index: int | tuple[int, int]
) -> None:
    law = Psmc(SETTING_C, JointTorqueBox([30.0] * n), n)
    state = PsmcState(tuple(1e-4 * i for i in range(n)), tuple(1e-6 * i for i in range(n)))
    snapshot = dataclasses.replace(state)
    before = law.step(state, **finite_args(n))
    args = finite_args(n)
    if isinstance(index, tuple):
        i, j = index
        args[name][i][j] = bad
        label = f"{name}[{i}][{j}] is {bad!r}"
    else:
        args[name][index] = bad
        label = f"{name}[{index}] is {bad!r}"
    with pytest.raises(NonFiniteInputError, match=re.escape(label)):
        law.step(state, **args)
    assert state == snapshot
    assert law.step(state, **finite_args(n)) == before


@pytest.mark.parametrize("n", [2, 3])
def test_non_finite_state_raises(n: int) -> None:
    law = Psmc(SETTING_C, None, n)
    state = PsmcState((math.nan,) + (0.0,) * (n - 1), (0.0,) * n)
    with pytest.raises(NonFiniteInputError, match=r"state\.a\[0\]"):
        law.step(state, [0.0] * n, [0.0] * n, [0.0] * n, [0.0] * n, np.eye(n).tolist())


@pytest.mark.parametrize("n", [2, 3])
def test_overflow_of_fstar_or_tau_star_raises_instead_of_commanding(n: int) -> None:
    law = Psmc(SETTING_C, JointTorqueBox([30.0] * n), n)
    eye = np.eye(n).tolist()
    with pytest.raises(NonFiniteInputError, match="f_star"):
        law.step(law.reset(), [1e305] * n, [0.0] * n, [-1e305] * n, [0.0] * n, eye)
    with pytest.raises(NonFiniteInputError, match="tau_star"):
        law.step(
            law.reset(), [0.0] * n, [0.0] * n, [1.0] * n, [0.0] * n, (np.eye(n) * 1e305).tolist()
        )


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("K", 0.0, "K must be > 0, got 0.0"),
        ("K", -5.0, "K must be > 0"),
        ("B", -1.0, "B must be >= 0, got -1.0"),
        ("L", -1e-9, "L must be >= 0"),
        ("H", -1, "H must be >= 0, got -1.0"),
        ("T", 0.0, "T must be > 0"),
        ("T", math.inf, "T must be finite"),
        ("K", math.nan, "K must be finite"),
        ("B", "300", "B must be a real number"),
        ("H", True, "H must be a real number"),
    ],
)
def test_bad_parameter_raises_naming_it(field: str, value: object, message: str) -> None:
    values: dict[str, object] = {"K": 80000.0, "B": 300.0, "L": 0.0, "H": 0.2, "T": 0.001}
    values[field] = value
    with pytest.raises(ParameterError, match=re.escape(message)):
        PsmcParams(**values)  # type: ignore[arg-type]


def test_parameters_are_normalised_to_float() -> None:
    params = PsmcParams(K=80000, B=np.float32(300.0), L=0, H=0.2, T=0.001)  # type: ignore[arg-type]
    assert all(type(getattr(params, f)) is float for f in "KBLHT")


@pytest.mark.parametrize(
    ("build", "message"),
    [
        (lambda: NormBall(0.0), "F must be > 0"),
        (lambda: NormBall(-1.0), "F must be > 0"),
        (lambda: NormBall(math.inf), "F must be finite"),
        (lambda: JointTorqueBox([]), "limits must name at least one"),
        (lambda: JointTorqueBox([30.0, 0.0]), "limits[1] must be > 0, got 0.0"),
        (lambda: JointTorqueBox([math.nan]), "limits[0] must be finite"),
        (lambda: Intersection(), "at least one allowable set"),
        (lambda: Intersection(NormBall(1.0), 3.0), "sets[1] must be an AllowableSet"),  # type: ignore[arg-type]
        (lambda: Psmc(SETTING_C, None, 0), "n must be an integer >= 1, got 0"),
        (lambda: Psmc(SETTING_C, None, 2.0), "n must be an integer"),  # type: ignore[arg-type]
        (lambda: Psmc({"K": 1.0}, None, 2), "params must be PsmcParams"),  # type: ignore[arg-type]
        (lambda: Psmc(SETTING_C, 40.0, 2), "allowable must be an AllowableSet"),  # type: ignore[arg-type]
    ],
)
def test_bad_construction_raises_parameter_error(build: object, message: str) -> None:
    with pytest.raises(ParameterError, match=re.escape(message)):
        build()  # type: ignore[operator]


@pytest.mark.parametrize(
    ("n", "changes", "message"),
    [
        (2, {"p": [0.0, 0.0, 0.0]}, "p has 3 entries, expected 2"),
        (3, {"v_d": [0.0]}, "v_d has 1 entries, expected 3"),
        (2, {"J": [[1.0, 0.0], [0.0]]}, "J is ragged"),
        (2, {"J": [[1.0, 0.0]]}, "J has 1 rows, expected 2"),
        (
            2,
            {"J": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]},
            "tau has 3 entries but JointTorqueBox has 2",
        ),
        (2, {"p": 0.5}, "p must be a sequence of 2 numbers"),
        (2, {"state": PsmcState((0.0,), (0.0,))}, "state.a has 1 entries, expected 2"),
    ],
)
def test_wrong_shapes_raise_parameter_error(n: int, changes: dict, message: str) -> None:
    law = Psmc(SETTING_C, JointTorqueBox([30.0, 30.0]), n)
    args: dict = {
        "state": law.reset(),
        "p": [0.0] * n,
        "v": [0.0] * n,
        "p_d": [0.1] * n,
        "v_d": [0.0] * n,
        "J": np.eye(n).tolist(),
    }
    args.update(changes)
    with pytest.raises(ParameterError, match=re.escape(message)):
        law.step(**args)
