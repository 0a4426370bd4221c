"""How the control law's gains behave on a known plant at the loop's period: a short,
pure simulation of the linear loop, for the configuration's plausibility check.

The loop the gateway closes is discrete: the position is sampled at SYNC k, the velocity
is its backward difference, and the torque computed from it acts from SYNC k+1 on (one
period of delay, held constant over the period). :func:`linear_growth` runs the paper's
law (eq. 29, :class:`psmc_hil.control.Psmc`) without force limits on one Cartesian axis of
mass m in exactly that loop, from a 1 mm error: within the force limits this is what the
arm does, so a growing error means the loop is unstable there (it then chatters against
the limits). :func:`friction_error` is the error the position gain needs to balance a
friction force. No I/O, no clock.
"""

from __future__ import annotations

import functools
import math

from psmc_hil.control import Psmc, PsmcParams

INITIAL_ERROR = 1e-3
"""Error the simulation starts from, m."""


@functools.lru_cache(maxsize=64)
def linear_growth(params: PsmcParams, mass: float, seconds: float = 1.0) -> float:
    """The largest error over the last tenth of ``seconds`` relative to the initial error.

    Well below 1: the loop settles; far above 1: it is unstable at this mass and period.

    :param params: the gains and the period T of eq. 29.
    :param mass: the Cartesian mass the axis moves, kg (> 0).
    """
    law = Psmc(params, None, 1)
    state = law.reset()
    period = params.T
    steps = max(10, round(seconds / period))
    position = previous = INITIAL_ERROR
    velocity = 0.0
    held = 0.0  # the force acting during this period: computed one period earlier
    largest = 0.0
    unit = ((1.0,),)
    for k in range(steps):
        out = law.step(state, (position,), ((position - previous) / period,), (0.0,), (0.0,), unit)
        state = out.state
        acceleration = held / mass
        previous = position
        position += velocity * period + 0.5 * acceleration * period * period
        velocity += acceleration * period
        held = out.f[0]
        if abs(position) > 1e3:  # diverged: no need to go on
            return abs(position) / INITIAL_ERROR
        if k >= steps - steps // 10:
            largest = max(largest, abs(position))
    return largest / INITIAL_ERROR


def friction_error(K: float, friction_force: float) -> float:
    """The error, m, at which the position gain K (N/m) balances ``friction_force`` (N)."""
    return friction_force / K


Mat2 = tuple[tuple[float, float], tuple[float, float]]


def cartesian_masses(
    J: Mat2, joint_inertia: tuple[float, float], tip_mass: float
) -> tuple[float, float]:
    """Eigenvalues (lightest first), kg, of the Cartesian inertia J⁻ᵀ diag(I) J⁻¹ + m·1 of a
    manipulator with joint inertias I (kg·m²) and a point mass m (kg) at the tip."""
    (a, b), (c, d) = J
    det = a * d - b * c
    inv = ((d / det, -b / det), (-c / det, a / det))
    i0, i1 = joint_inertia
    # Λ = invᵀ diag(i0, i1) inv + m·1, symmetric 2×2
    l00 = i0 * inv[0][0] ** 2 + i1 * inv[1][0] ** 2 + tip_mass
    l01 = i0 * inv[0][0] * inv[0][1] + i1 * inv[1][0] * inv[1][1]
    l11 = i0 * inv[0][1] ** 2 + i1 * inv[1][1] ** 2 + tip_mass
    return _symmetric_eigenvalues(l00, l01, l11)


def largest_singular_value(J: Mat2) -> float:
    """σ_max of J, m/rad: the most tool travel per radian of joint motion."""
    (a, b), (c, d) = J
    return math.sqrt(_symmetric_eigenvalues(a * a + c * c, a * b + c * d, b * b + d * d)[1])


def _symmetric_eigenvalues(a: float, b: float, d: float) -> tuple[float, float]:
    mean = 0.5 * (a + d)
    radius = math.hypot(0.5 * (a - d), b)
    return mean - radius, mean + radius
