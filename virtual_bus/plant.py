"""The paper's 2-DOF planar parallel-link manipulator as a rigid-body plant (Section IV, Fig. 6).

A five-bar in the horizontal plane (no gravity) driven by two joint torques at the motor output
axes, with the kinematics of :mod:`psmc_hil.kinematics` on the plant's *own* geometry (so the
controller's model may differ from the "robot"). This module imports nothing else of
``psmc_hil``: the plant stands in for hardware.

Model (lumped masses; docs/plant.md has the parameters and the error figures):

- Joint i carries a constant inertia I_i = N² J_rotor + m_prox,i a_i²/3 + (m_dist,i/2) a_i²: the
  rotor and wave generator reflected through the gear ratio N, the proximal link as a uniform
  bar about its motor axis, and half the distal link lumped at the elbow. The other halves of
  the distal links and the end effector form a point mass m_t at the tip p(q).
- Kinetic energy T = ½ q̇ᵀ diag(I) q̇ + ½ m_t |J q̇|², so Lagrange's equations give
  M(q) q̈ + m_t Jᵀ (J̇ q̇) = τ + Jᵀ f_ext − τ_friction with M(q) = diag(I) + m_t JᵀJ. The
  velocity-product term J̇ q̇ is exact for this model (a quadratic form in q̇ from
  :meth:`~psmc_hil.kinematics.FiveBar.forward_jacobian_and_rate`), so without friction and
  torque the energy is conserved up to the integrator's error.
- Actuators: the applied torque follows the commanded one through a first-order lag (the drive's
  current loop), integrated exactly for a command held over the sub-step.
- Friction per joint: Coulomb (while sliding), stiction (break-away, at rest) and viscous. Each
  sub-step solves the implicit (backward Euler) velocity update with set-valued friction exactly:
  the new velocity minimises ½ (v − v*)ᵀ M (v − v*) + h Σ (F_i |v_i| + ½ b_i v_i²), a strictly
  convex problem, solved in closed form for the 2×2 coupling (both joints sliding, one stuck, or
  both stuck). A stuck joint has velocity exactly 0 and its angle does not change; there is no
  velocity window and no chatter. F_i is the stiction for a joint at rest at the start of the
  sub-step and the Coulomb level otherwise.
- Hard stops: each joint has mechanical stops (``params.joint_limits``); a joint reaching one
  rests on it (inelastic impact: its velocity drops to 0, the other joint's does not change).
  The default stops keep the paper's five-bar at least 0.17 away from any singularity.
- Environment: walls (spring-damper half-planes) and external force windows act at the tip
  through Jᵀ.

Time: integer ns from 0 at construction. Sub-steps lie on a fixed grid of ``params.substep``;
:meth:`FiveBarPlant.advance_to` cuts a sub-step short only at its target time or at an event
boundary. The configuration-dependent terms (M(q), J(q), the J̇q̇ coefficients) are evaluated
every ``params.config_update_substeps`` sub-steps at the predicted midpoint of that interval
(second-order accurate); within it the tip position is linearised, p ≈ p_m + J (q − q_m).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence

from psmc_hil.errors import KinematicsError, NonFiniteInputError
from psmc_hil.kinematics import FiveBar
from virtual_bus.errors import PlantError, SpecError
from virtual_bus.plant_params import (
    PLANT_EVENT_KINDS,
    ForceWindow,
    PlantEvent,
    PlantParams,
    Wall,
    plant_event_from_mapping,
)

__all__ = [
    "PLANT_EVENT_KINDS",
    "PLANT_SINGULAR_LIMIT",
    "FiveBarPlant",
    "ForceWindow",
    "PlantError",
    "PlantEvent",
    "PlantParams",
    "Wall",
    "plant_event_from_mapping",
]

#: The plant refuses poses whose singularity measure (σ_min/σ_max of J) falls to this value:
#: at a type-2 singularity M(q) becomes unbounded, past it the model has no meaning.
PLANT_SINGULAR_LIMIT = 1e-3

_NEVER = 1 << 62  # ns: later than any simulated time
#: Lengths of short sub-steps whose torque-lag factors are kept (the cache then starts over).
_LAG_CACHE_SIZE = 1024
#: The configuration terms of :meth:`FiveBarPlant._config_terms`: 17 floats, fixed length so
#: that the compiled module keeps them unboxed.
_Terms = tuple[
    float, float, float, float, float, float, float, float, float,
    float, float, float, float, float, float, float, float,
]  # fmt: skip


class FiveBarPlant:
    """Rigid-body dynamics of the five-bar, starting at rest at joint angles ``q0``.

    Not thread-safe: one owner (the rig's medium lock serialises the drives' calls).

    :param params: plant parameters (geometry, inertias, friction, actuators, environment).
    :param q0: initial joint angles at the output axes, rad.
    :param events: walls and force windows of the scenario, added to ``params.wall`` and
        ``params.external_force``.
    :raises SpecError: ``q0`` is not two finite angles of a pose the plant can model, within
        the joint stops; or an event is neither a :class:`Wall` nor a :class:`ForceWindow`.
    """

    def __init__(
        self,
        params: PlantParams,
        q0: Sequence[float],
        events: Sequence[PlantEvent] = (),
    ) -> None:
        self.params = params
        self._kin = FiveBar(params.geometry, singular_threshold=PLANT_SINGULAR_LIMIT)
        geometry = params.geometry
        reflected = params.gear_ratio**2 * params.rotor_inertia
        a0, a1 = geometry.proximal
        (mp0, mp1), (md0, md1) = params.proximal_mass, params.distal_mass
        #: Constant joint inertias I_i, kg·m² at the output axes.
        self.joint_inertia = (
            reflected + mp0 * a0 * a0 / 3.0 + 0.5 * md0 * a0 * a0,
            reflected + mp1 * a1 * a1 / 3.0 + 0.5 * md1 * a1 * a1,
        )
        #: Point mass at the tip, kg.
        self.tip_mass = params.tip_mass + 0.5 * (md0 + md1)
        try:
            if len(q0) != 2:
                raise ValueError(f"{len(q0)} angles, not 2")
            start = (float(q0[0]), float(q0[1]))
            self._kin.forward_and_jacobian(start)
        except (KinematicsError, NonFiniteInputError, TypeError, ValueError) as err:
            raise SpecError("q0", f"not a pose the plant can model: {err}") from None
        self._q0, self._q1 = start
        inf = math.inf
        self._limits = params.joint_limits or ((-inf, inf), (-inf, inf))
        for i, (lo, hi) in enumerate(self._limits):
            if not lo <= start[i] <= hi:
                raise SpecError(
                    "q0", f"joint {i} at {start[i]!r} rad is outside its stops [{lo!r}, {hi!r}] rad"
                )
        self._v0 = self._v1 = 0.0
        self._cmd0 = self._cmd1 = 0.0
        self._ta0 = self._ta1 = 0.0
        self._t = 0
        self._h_ns = params.substep_ns
        self._h = self._h_ns * 1e-9
        self._refresh_period = params.config_update_substeps
        self._lag_full = self._lag(self._h)
        #: (decay, beta) of the sub-steps cut short, by their length in ns (:meth:`_lag`).
        self._short_lags: dict[int, tuple[float, float]] = {}
        self._jam: PlantError | None = None
        walls = [params.wall] if params.wall is not None else []
        forces = [params.external_force] if params.external_force is not None else []
        for event in events:
            if isinstance(event, Wall):
                walls.append(event)
            elif isinstance(event, ForceWindow):
                forces.append(event)
            else:
                raise SpecError("events", f"not a plant event: {event!r}")
        self._walls = tuple(walls)
        self._forces = tuple(forces)
        self._origin = 0
        self._build_timeline()
        self._terms = self._config_terms(self._q0, self._q1, 0.0, 0.0, 0)

    # -- public state -----------------------------------------------------------------------

    @property
    def time_ns(self) -> int:
        """Plant time, ns. RT-safe."""
        return self._t

    def joint_position(self, i: int) -> float:
        """Angle of joint ``i`` at its output axis, rad. RT-safe.

        :raises PlantError: ``i`` is not 0 or 1.
        """
        if i == 0:
            return self._q0
        if i == 1:
            return self._q1
        raise PlantError(f"no joint {i!r}: the five-bar has joints 0 and 1")

    def joint_velocity(self, i: int) -> float:
        """Velocity of joint ``i`` at its output axis, rad/s. RT-safe.

        :raises PlantError: ``i`` is not 0 or 1.
        """
        if i == 0:
            return self._v0
        if i == 1:
            return self._v1
        raise PlantError(f"no joint {i!r}: the five-bar has joints 0 and 1")

    def applied_torque(self, i: int) -> float:
        """Torque actuator ``i`` applies now (after the rise lag), N·m. RT-safe.

        :raises PlantError: ``i`` is not 0 or 1.
        """
        if i == 0:
            return self._ta0
        if i == 1:
            return self._ta1
        raise PlantError(f"no joint {i!r}: the five-bar has joints 0 and 1")

    def set_joint_torque(self, i: int, tau: float) -> None:
        """Command the output-axis torque of joint ``i`` from now on, N·m. RT-safe.

        The applied torque follows with the time constant ``params.torque_time_constant``.
        Call :meth:`advance_to` first: the command acts from the plant's current time.

        :raises PlantError: ``i`` is not 0 or 1, or ``tau`` is not finite.
        """
        tau = float(tau)
        if tau - tau != 0.0:
            raise PlantError(f"torque for joint {i!r} is not finite: {tau!r}")
        if i == 0:
            self._cmd0 = tau
        elif i == 1:
            self._cmd1 = tau
        else:
            raise PlantError(f"no joint {i!r}: the five-bar has joints 0 and 1")

    def tip_position(self) -> tuple[float, float]:
        """Tip position from the exact forward kinematics, m. Not RT-critical."""
        return self._kin.forward((self._q0, self._q1))

    def energy(self) -> float:
        """Kinetic energy ½ q̇ᵀ M(q) q̇ with M at the exact current pose, J. Not RT-critical."""
        (j00, j01), (j10, j11) = self._kin.jacobian((self._q0, self._q1))
        v0, v1 = self._v0, self._v1
        vx = j00 * v0 + j01 * v1
        vy = j10 * v0 + j11 * v1
        i0, i1 = self.joint_inertia
        return 0.5 * (i0 * v0 * v0 + i1 * v1 * v1 + self.tip_mass * (vx * vx + vy * vy))

    def contact_force(self) -> tuple[float, float]:
        """Force the walls present now exert on the tip, N, at the exact pose and velocity."""
        (px, py), ((j00, j01), (j10, j11)) = self._kin.forward_and_jacobian((self._q0, self._q1))
        vx = j00 * self._v0 + j01 * self._v1
        vy = j10 * self._v0 + j11 * self._v1
        fx = fy = 0.0
        for nx, ny, offset, k, c in self._active_walls:
            depth = offset - nx * px - ny * py
            fn = k * depth - c * (nx * vx + ny * vy)
            if depth > 0.0 and fn > 0.0:
                fx += fn * nx
                fy += fn * ny
        return fx, fy

    def start_scenario(self, origin_ns: int) -> None:
        """Set the plant time of scenario time 0: wall and force windows count from it.

        Until called, scenario time 0 is plant time 0.
        """
        self._origin = int(origin_ns)
        self._build_timeline()

    # -- integration ------------------------------------------------------------------------

    def advance_to(self, t_ns: int) -> None:
        """Integrate from :attr:`time_ns` to ``t_ns`` (lazy: nothing happens for ``t_ns`` now).

        RT-safe; about 25 µs per simulated ms at the defaults (tools/bench_plant.py).

        :raises PlantError: ``t_ns`` lies in the past, or the mechanism left its working mode
            (then the state stays at the last good sub-step).
        """
        t = self._t
        if t_ns <= t:
            if t_ns < t:
                raise PlantError(f"cannot go back in time: plant at {t} ns, asked for {t_ns} ns")
            return
        if self._jam is not None:
            raise self._jam
        h_ns = self._h_ns
        period = self._refresh_period
        try:
            while t < t_ns:
                k, rem = divmod(t, h_ns)
                if rem == 0 and k % period == 0:
                    self._refresh_terms(t)
                if t >= self._next_event:
                    self._update_events(t)
                # Run of sub-steps with the same constants: full ones up to the next
                # refresh, event or target; else one sub-step cut short by the event or target.
                next_event = self._next_event
                limit = t_ns if t_ns < next_event else next_event
                if rem == 0 and limit - t >= h_ns:
                    refresh_at = (k - k % period + period) * h_ns
                    if refresh_at < limit:
                        limit = refresh_at
                    n = (limit - t) // h_ns
                    t += n * h_ns
                    decay, beta = self._lag_full
                    self._substeps(n, self._h, decay, beta)
                else:
                    end = t - rem + h_ns
                    if end > limit:
                        end = limit
                    decay, beta = self._short_lag(end - t)
                    h = (end - t) * 1e-9
                    t = end
                    self._substeps(1, h, decay, beta)
        except PlantError as err:
            self._jam = err
            raise
        finally:
            self._t = t
            if t >= self._next_event:  # a window opens or closes exactly at t
                self._update_events(t)

    def _refresh_terms(self, t: int) -> None:
        """M(q), J(q), p(q), J̇q̇ at the predicted midpoint of the next refresh interval (second
        order), which cannot lie beyond the stops."""
        (lo0, hi0), (lo1, hi1) = self._limits
        half = 0.5 * self._refresh_period * self._h
        v0, v1 = self._v0, self._v1
        self._terms = self._config_terms(
            min(max(self._q0 + half * v0, lo0), hi0),
            min(max(self._q1 + half * v1, lo1), hi1),
            v0,
            v1,
            t,
        )

    def _short_lag(self, h_ns: int) -> tuple[float, float]:
        """(decay, beta) of a sub-step of ``h_ns`` cut short, cached by its length."""
        lags = self._short_lags
        lag = lags.get(h_ns)
        if lag is None:
            if len(lags) >= _LAG_CACHE_SIZE:
                lags.clear()
            lag = lags[h_ns] = self._lag(h_ns * 1e-9)
        return lag

    def _substeps(self, n: int, h: float, decay: float, beta: float) -> None:
        """``n`` sub-steps of ``h`` s with the current configuration terms, events and commands.

        Backward-Euler velocity update with the exact friction solve, the actuator lag, walls
        and external force through Jᵀ, and the hard stops (see the module docstring).
        """
        params = self.params
        b = params.viscous_friction
        q0, q1, v0, v1 = self._q0, self._q1, self._v0, self._v1
        cmd0, cmd1 = self._cmd0, self._cmd1
        qm0, qm1, pmx, pmy, j00, j01, j10, j11, m00, m01, m11, c00, c01, c02, c10, c11, c12 = (
            self._terms
        )
        (lo0, hi0), (lo1, hi1) = self._limits
        walls = self._active_walls
        fx_ext, fy_ext = self._active_force
        k00 = m00 + h * b
        k11 = m11 + h * b
        kdet = 1.0 / (k00 * k11 - m01 * m01)
        f_stick = h * params.stiction
        f_slide = h * params.coulomb_friction
        # Actuator lag, as the gap e = applied − commanded: it decays by `decay` per
        # sub-step, and the mean applied torque over a sub-step is cmd + beta·e.
        e0 = self._ta0 - cmd0
        e1 = self._ta1 - cmd1
        for _ in range(n):
            # Generalised forces but friction: actuators − Coriolis/centripetal + Jᵀf.
            n0 = cmd0 + beta * e0 - (c00 * v0 + c01 * v1) * v0 - c02 * v1 * v1
            n1 = cmd1 + beta * e1 - (c10 * v0 + c11 * v1) * v0 - c12 * v1 * v1
            e0 *= decay
            e1 *= decay
            fx = fx_ext
            fy = fy_ext
            if walls:
                dq0 = q0 - qm0
                dq1 = q1 - qm1
                px = pmx + j00 * dq0 + j01 * dq1
                py = pmy + j10 * dq0 + j11 * dq1
                vx = j00 * v0 + j01 * v1
                vy = j10 * v0 + j11 * v1
                for nx, ny, offset, kw, cw in walls:
                    depth = offset - nx * px - ny * py
                    if depth > 0.0:
                        fn = kw * depth - cw * (nx * vx + ny * vy)
                        if fn > 0.0:
                            fx += fn * nx
                            fy += fn * ny
            if fx != 0.0 or fy != 0.0:
                n0 += j00 * fx + j10 * fy
                n1 += j01 * fx + j11 * fy
            # Momentum predictor p* = M v + h n, then the exact friction solve.
            p0 = m00 * v0 + m01 * v1 + h * n0
            p1 = m01 * v0 + m11 * v1 + h * n1
            if v0 != 0.0 and v1 != 0.0:
                # Fast path: both joints keep sliding the way they go.
                r0 = p0 - f_slide if v0 > 0.0 else p0 + f_slide
                r1 = p1 - f_slide if v1 > 0.0 else p1 + f_slide
                u0 = (k11 * r0 - m01 * r1) * kdet
                u1 = (k00 * r1 - m01 * r0) * kdet
                if u0 * v0 > 0.0 and u1 * v1 > 0.0:
                    v0 = u0
                    v1 = u1
                else:
                    v0, v1 = _friction_solve(p0, p1, f_slide, f_slide, k00, k11, m01, kdet)
            else:
                v0, v1 = _friction_solve(
                    p0,
                    p1,
                    f_stick if v0 == 0.0 else f_slide,
                    f_stick if v1 == 0.0 else f_slide,
                    k00,
                    k11,
                    m01,
                    kdet,
                )
            q0 += h * v0
            q1 += h * v1
            # Hard stops: a joint that passed its stop rests on it (inelastic impact).
            if q0 < lo0:
                q0 = lo0
                v0 = 0.0
            elif q0 > hi0:
                q0 = hi0
                v0 = 0.0
            if q1 < lo1:
                q1 = lo1
                v1 = 0.0
            elif q1 > hi1:
                q1 = hi1
                v1 = 0.0
        self._q0, self._q1, self._v0, self._v1 = q0, q1, v0, v1
        self._ta0 = cmd0 + e0
        self._ta1 = cmd1 + e1

    # -- internals --------------------------------------------------------------------------

    def _lag(self, h: float) -> tuple[float, float]:
        """(decay, beta) of the torque lag over a sub-step h: end = cmd + (start − cmd) decay,
        mean = cmd + (start − cmd) beta (exact for a command held over the sub-step)."""
        t_lag = self.params.torque_time_constant
        if t_lag == 0.0:
            return 0.0, 0.0
        x = h / t_lag
        decay = math.exp(-x)
        return decay, -math.expm1(-x) / x

    def _config_terms(
        self, q0: float, q1: float, v0: float, v1: float, t_ns: int
    ) -> _Terms:
        """M(q), J(q), p(q) and the Coriolis coefficients at q (q̇ and t only for the message).

        :returns: (q0, q1, px, py, J00, J01, J10, J11, M00, M01, M11, c00, c01, c02, c10, c11,
            c12) where the Coriolis torque is c_i = c_i0 q̇0² + c_i1 q̇0 q̇1 + c_i2 q̇1².
        :raises PlantError: the mechanism cannot be modelled at q.
        """
        try:
            (px, py), ((j00, j01), (j10, j11)), (dx, dy) = self._kin.forward_jacobian_and_rate(
                (q0, q1)
            )
        except (KinematicsError, NonFiniteInputError) as err:
            raise PlantError(
                f"at t = {t_ns * 1e-9:.6f} s the five-bar left its working mode "
                f"(q = ({q0:.6g}, {q1:.6g}) rad, q̇ = ({v0:.6g}, {v1:.6g}) rad/s): {err}"
            ) from err
        m = self.tip_mass
        i0, i1 = self.joint_inertia
        return (
            q0,
            q1,
            px,
            py,
            j00,
            j01,
            j10,
            j11,
            i0 + m * (j00 * j00 + j10 * j10),
            m * (j00 * j01 + j10 * j11),
            i1 + m * (j01 * j01 + j11 * j11),
            m * (j00 * dx[0] + j10 * dy[0]),
            m * (j00 * dx[1] + j10 * dy[1]),
            m * (j00 * dx[2] + j10 * dy[2]),
            m * (j01 * dx[0] + j11 * dy[0]),
            m * (j01 * dx[1] + j11 * dy[1]),
            m * (j01 * dx[2] + j11 * dy[2]),
        )

    def _build_timeline(self) -> None:
        """Event windows in plant ns, the sorted boundaries, and the active set now."""
        origin = self._origin

        def window(start: float | None, end: float | None) -> tuple[int, int]:
            return (
                -_NEVER if start is None else origin + round(start * 1e9),
                _NEVER if end is None else origin + round(end * 1e9),
            )

        self._wall_windows = [
            (
                window(w.start, w.end),
                (
                    w.normal[0],
                    w.normal[1],
                    w.normal[0] * w.point[0] + w.normal[1] * w.point[1],
                    w.stiffness,
                    w.damping,
                ),
            )
            for w in self._walls
        ]
        self._force_windows = [(window(f.start, f.end), f.force) for f in self._forces]
        self._boundaries = sorted(
            {
                t
                for (start, end), _ in (*self._wall_windows, *self._force_windows)
                for t in (start, end)
                if abs(t) != _NEVER
            }
        )
        self._update_events(self._t)

    def _update_events(self, t: int) -> None:
        """Active walls and total external force at plant time ``t``, and the next boundary."""
        self._active_walls = tuple(
            wall for (start, end), wall in self._wall_windows if start <= t < end
        )
        fx = fy = 0.0
        for (start, end), (f_x, f_y) in self._force_windows:
            if start <= t < end:
                fx += f_x
                fy += f_y
        self._active_force = (fx, fy)
        i = bisect.bisect_right(self._boundaries, t)
        self._next_event = self._boundaries[i] if i < len(self._boundaries) else _NEVER


def _friction_solve(
    p0: float, p1: float, f0: float, f1: float, k00: float, k11: float, m01: float, kdet: float
) -> tuple[float, float]:
    """New joint velocities: argmin ½ vᵀK v − pᵀv + f0 |v0| + f1 |v1|, K = M + h·diag(b).

    Exact case analysis of the strictly convex problem. With joint 1 held at 0, the best v0
    shrinks p0 by f0; that is the optimum iff the residual r1 = p1 − m01 v0 is within ±f1.
    Likewise with joint 0 held. Otherwise neither is at 0, and by convexity each moves the
    way its residual from the held case points (the derivative of the partial minimum at 0),
    which fixes the signs of the linear solve.
    """
    u0 = (p0 - f0 if p0 > f0 else p0 + f0 if p0 < -f0 else 0.0) / k00
    r1 = p1 - m01 * u0
    if -f1 <= r1 <= f1:
        return u0, 0.0
    u1 = (p1 - f1 if p1 > f1 else p1 + f1 if p1 < -f1 else 0.0) / k11
    r0 = p0 - m01 * u1
    if -f0 <= r0 <= f0:
        return 0.0, u1
    s0 = p0 - f0 if r0 > 0.0 else p0 + f0
    s1 = p1 - f1 if r1 > 0.0 else p1 + f1
    return (k11 * s0 - m01 * s1) * kdet, (k00 * s1 - m01 * s0) * kdet
