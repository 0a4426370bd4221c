"""Planar kinematics of the paper's robot (Section IV, Fig. 6) and of a serial 2-link arm.

Pure: no I/O, no clock, no globals beyond immutable defaults. Angles in rad, lengths in m.

Both classes share one API, used by the 1 kHz loop (the PSMC of eq. 29 works on the
end-effector position p; the joint-torque limit of eq. 30 needs τ = Jᵀ f):

- ``forward(q) -> (x, y)``; ``jacobian(q) -> ((J00, J01), (J10, J11))`` with J = ∂p/∂q;
- ``forward_and_jacobian(q) -> (p, J)`` in one call (RT-safe: scalar math, no allocation
  beyond the result tuples);
- ``inverse(p) -> q`` for start poses, in the fixed working mode;
- ``singularity(q) -> float`` in [0, 1]: the inverse condition number σ_min/σ_max of J
  (0 at a singularity of either kind, 1 when J is isotropic). Both rows and both columns of J
  have the same unit (m/rad), so the ratio is unit-consistent.

``FiveBar.forward_jacobian_and_rate(q)`` adds the velocity-product term J̇q̇ for the plant's
dynamics (:mod:`virtual_bus.plant`); the loop does not need it.

A pose whose measure is at or below the ``singular_threshold`` given at construction raises
:class:`~psmc_hil.errors.SingularPoseError` from ``jacobian``, ``forward_and_jacobian`` and
``inverse``; a pose where the mechanism cannot close raises
:class:`~psmc_hil.errors.UnreachablePoseError`; NaN or infinite input raises
:class:`~psmc_hil.errors.NonFiniteInputError`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from psmc_hil.errors import (
    NonFiniteInputError,
    ParameterError,
    SingularPoseError,
    UnreachablePoseError,
)

Vec2 = tuple[float, float]
Mat2 = tuple[tuple[float, float], tuple[float, float]]
#: Coefficients of a vector quadratic form in q̇: ((x00, x01, x11), (y00, y01, y11)) such that
#: the vector equals (x00 q̇0² + x01 q̇0 q̇1 + x11 q̇1², y00 q̇0² + y01 q̇0 q̇1 + y11 q̇1²).
Quad2 = tuple[tuple[float, float, float], tuple[float, float, float]]

DEFAULT_SINGULAR_THRESHOLD = 0.05
"""Default ``singular_threshold``: below 1/20 the Jacobian amplifies errors 20× anisotropically."""


def _check_length(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value) or value <= 0.0:
        raise ParameterError(f"{name} must be a finite length > 0 m, got {value!r}")
    return value


def _check_threshold(value: float) -> float:
    value = float(value)
    if not (0.0 < value < 1.0):
        raise ParameterError(f"singular_threshold must be in (0, 1), got {value!r}")
    return value


def _check_finite(what: str, a: float, b: float) -> None:
    # x - x is 0.0 for every finite float and NaN for NaN and ±inf: one subtraction per value.
    if a - a != 0.0 or b - b != 0.0:
        raise NonFiniteInputError(f"{what} is not finite: ({a!r}, {b!r})")


def _inverse_condition(j00: float, j01: float, j10: float, j11: float) -> float:
    """σ_min/σ_max of a 2×2 matrix (0 for the zero matrix).

    With g = 2|det|/‖J‖_F² = 2r/(1 + r²) for r = σ_min/σ_max, r = g/(1 + √(1 − g²))
    (the cancellation-free root).
    """
    frob = j00 * j00 + j01 * j01 + j10 * j10 + j11 * j11
    if frob == 0.0:
        return 0.0
    g = min(1.0, 2.0 * abs(j00 * j11 - j01 * j10) / frob)
    return g / (1.0 + math.sqrt(1.0 - g * g))


def _g_of(threshold: float) -> float:
    """The value of g = 2r/(1 + r²) at r = ``threshold`` (g is increasing in r on [0, 1])."""
    return 2.0 * threshold / (1.0 + threshold * threshold)


def _wrap(angle: float) -> float:
    """Wrap to (−π, π]."""
    wrapped = math.remainder(angle, math.tau)
    return math.pi if wrapped == -math.pi else wrapped


@dataclass(frozen=True, slots=True)
class FiveBarGeometry:
    """Geometry of a planar five-bar (2-DOF parallel-link) mechanism.

    The two actuated joints (motor output axes) sit on the x axis at (−d/2, 0) and (+d/2, 0).
    Proximal link i turns about its motor axis; distal link i joins its elbow to the end
    effector. Index 0 is the left side, 1 the right side.

    :param base_separation: d, distance between the two motor axes, m (> 0).
    :param proximal: lengths of the proximal links (left, right), m (> 0).
    :param distal: lengths of the distal links (left, right), m (> 0).
    :raises ParameterError: a length is not finite and positive, or the motors are so far
        apart that the linkage can never close (d ≥ sum of all four link lengths).
    """

    base_separation: float
    proximal: tuple[float, ...]  # two, checked below (a Vec2 once constructed)
    distal: tuple[float, ...]

    def __post_init__(self) -> None:
        d = _check_length("base_separation", self.base_separation)
        if len(self.proximal) != 2 or len(self.distal) != 2:
            raise ParameterError("proximal and distal must each hold two lengths (left, right)")
        proximal = (
            _check_length("proximal[0]", self.proximal[0]),
            _check_length("proximal[1]", self.proximal[1]),
        )
        distal = (
            _check_length("distal[0]", self.distal[0]),
            _check_length("distal[1]", self.distal[1]),
        )
        if d >= proximal[0] + proximal[1] + distal[0] + distal[1]:
            raise ParameterError(
                f"base_separation {d!r} m is too large: the linkage can never close"
            )
        object.__setattr__(self, "base_separation", d)
        object.__setattr__(self, "proximal", proximal)
        object.__setattr__(self, "distal", distal)


class FiveBar:
    """Kinematics of the five-bar in its working mode: tip above, elbows outward.

    Joint angles q = (q0, q1) are the proximal-link angles at the motor output axes, measured
    from +x, counter-clockwise positive. Elbow i is at E_i = B_i + a_i (cos q_i, sin q_i).

    The assembly mode is fixed: the end effector P is the intersection of the circles of
    radius b_i about E_i that lies to the left of the direction E0 → E1 (above the elbows when
    E0 is left of E1). With w_i = P − E_i this means det[w0; w1] ≥ 0; det = 0 is the type-2
    (parallel) singularity, where the distal links are collinear. The loop-closure equations
    w_i · w_i = b_i² give A ṗ = C q̇ with A = [w0ᵀ; w1ᵀ] and C = diag(c_i),
    c_i = a_i (cos q_i w_iy − sin q_i w_ix); c_i = 0 is the type-1 (serial) singularity, where
    proximal and distal link i are aligned. Hence J = A⁻¹ C.

    The working mode of :meth:`inverse` is "elbows outward": elbow 0 lies counter-clockwise of
    the ray B0 → P, elbow 1 clockwise of the ray B1 → P.

    :param geometry: link lengths and motor positions.
    :param singular_threshold: poses whose :meth:`singularity` is at or below this value
        raise :class:`SingularPoseError`; in (0, 1).
    :raises ParameterError: the threshold is outside (0, 1).
    """

    __slots__ = (
        "_a0",
        "_a1",
        "_b0",
        "_b0sq",
        "_b1",
        "_b1sq",
        "_bx0",
        "_bx1",
        "_g_min",
        "geometry",
        "singular_threshold",
    )

    def __init__(
        self, geometry: FiveBarGeometry, singular_threshold: float = DEFAULT_SINGULAR_THRESHOLD
    ) -> None:
        self.geometry = geometry
        self.singular_threshold = _check_threshold(singular_threshold)
        self._g_min = _g_of(self.singular_threshold)
        self._bx0 = -0.5 * geometry.base_separation
        self._bx1 = 0.5 * geometry.base_separation
        self._a0, self._a1 = geometry.proximal
        self._b0, self._b1 = geometry.distal
        self._b0sq = self._b0 * self._b0
        self._b1sq = self._b1 * self._b1

    def __repr__(self) -> str:
        return f"FiveBar({self.geometry!r}, singular_threshold={self.singular_threshold!r})"

    def _solve(
        self, q0: float, q1: float
    ) -> tuple[float, float, float, float, float, float, float, float, float, float]:
        """Solve the loop closure at q: the circles of radius b_i about the elbows E_i.

        :returns: (E0x, E0y, ux, uy, rx, ry, cos q0, sin q0, cos q1, sin q1) with u = E1 − E0
            and r = P − E0 as solved (P = E0 + r).
        :raises NonFiniteInputError: q is not finite.
        :raises UnreachablePoseError: the distal links cannot meet.
        """
        _check_finite("joint angles q", q0, q1)
        cq0 = math.cos(q0)
        sq0 = math.sin(q0)
        cq1 = math.cos(q1)
        sq1 = math.sin(q1)
        e0x = self._bx0 + self._a0 * cq0
        e0y = self._a0 * sq0
        ux = self._bx1 + self._a1 * cq1 - e0x
        uy = self._a1 * sq1 - e0y
        l_sq = ux * ux + uy * uy
        # Distance from E0 along E0→E1 to the chord, and half the chord, both over |E0E1|:
        # P = E0 + (along·u + height·perp(u)) / |u|², perp(u) = (−uy, ux).
        along = 0.5 * (self._b0sq - self._b1sq + l_sq)
        h_sq = self._b0sq * l_sq - along * along
        if h_sq < 0.0 or l_sq == 0.0:
            raise self._not_closing(q0, q1, l_sq)
        height = math.sqrt(h_sq)
        rx = (along * ux - height * uy) / l_sq
        ry = (along * uy + height * ux) / l_sq
        return e0x, e0y, ux, uy, rx, ry, cq0, sq0, cq1, sq1

    def _columns(
        self, w0x: float, w0y: float, ux: float, uy: float,
        cq0: float, sq0: float, cq1: float, sq1: float,
    ) -> tuple[float, float, float, float]:
        """(w1x, w1y, c0, c1) for the elbow-to-tip vector w0 of side 0: w1 = w0 − u and
        c_i = a_i (cos q_i w_iy − sin q_i w_ix)."""
        w1x = w0x - ux
        w1y = w0y - uy
        c0 = self._a0 * (cq0 * w0y - sq0 * w0x)
        c1 = self._a1 * (cq1 * w1y - sq1 * w1x)
        return w1x, w1y, c0, c1

    def _close(
        self, q0: float, q1: float
    ) -> tuple[float, float, float, float, float, float, float, float, float, float, float, float]:
        """The closure at q with the elbow-to-tip vectors taken from the tip, w_i = P − E_i.

        :returns: (px, py, w0x, w0y, w1x, w1y, c0, c1, cos q0, sin q0, cos q1, sin q1).
        :raises NonFiniteInputError: q is not finite.
        :raises UnreachablePoseError: the distal links cannot meet.
        """
        e0x, e0y, ux, uy, rx, ry, cq0, sq0, cq1, sq1 = self._solve(q0, q1)
        px = e0x + rx
        py = e0y + ry
        w0x = px - e0x
        w0y = py - e0y
        w1x, w1y, c0, c1 = self._columns(w0x, w0y, ux, uy, cq0, sq0, cq1, sq1)
        return px, py, w0x, w0y, w1x, w1y, c0, c1, cq0, sq0, cq1, sq1

    def _jacobian_checked(
        self,
        q0: float,
        q1: float,
        w0x: float,
        w0y: float,
        w1x: float,
        w1y: float,
        c0: float,
        c1: float,
    ) -> tuple[float, float, float, float]:
        """J = A⁻¹ C, after checking the singularity measure against the threshold.

        J·det A = adj(A) C has det = det A · c0 c1 and ‖·‖_F² = c0² b1² + c1² b0², so the
        measure needs no division and is defined at the singularity itself.
        """
        det_a = w0x * w1y - w0y * w1x
        frob = c0 * c0 * self._b1sq + c1 * c1 * self._b0sq
        if 2.0 * abs(det_a * c0 * c1) <= self._g_min * frob:
            raise self._singular(q0, q1, det_a, c0, c1)
        inv = 1.0 / det_a
        return w1y * c0 * inv, -w0y * c1 * inv, -w1x * c0 * inv, w0x * c1 * inv

    def _not_closing(self, q0: float, q1: float, l_sq: float) -> UnreachablePoseError:
        return UnreachablePoseError(
            f"five-bar does not close at q = ({q0!r}, {q1!r}): elbows "
            f"{math.sqrt(l_sq)!r} m apart, distal links {self._b0!r} + {self._b1!r} m"
        )

    def _singular(
        self, q0: float, q1: float, det_a: float, c0: float, c1: float
    ) -> SingularPoseError:
        return SingularPoseError(
            f"five-bar pose q = ({q0!r}, {q1!r}) is singular: measure "
            f"{self._measure(det_a, c0, c1)!r} <= threshold {self.singular_threshold!r}"
        )

    def _measure(self, det_a: float, c0: float, c1: float) -> float:
        frob = c0 * c0 * self._b1sq + c1 * c1 * self._b0sq
        if frob == 0.0:
            return 0.0
        g = min(1.0, 2.0 * abs(det_a * c0 * c1) / frob)
        return g / (1.0 + math.sqrt(1.0 - g * g))

    def forward(self, q: Vec2) -> Vec2:
        """End-effector position p = (x, y) in m from joint angles q in rad.

        RT-safe.

        :raises NonFiniteInputError: q is not finite.
        :raises UnreachablePoseError: the linkage cannot close at q.
        """
        c = self._close(q[0], q[1])
        return c[0], c[1]

    def jacobian(self, q: Vec2) -> Mat2:
        """Analytic J = ∂p/∂q in m/rad, rows x, y; columns q0, q1.

        RT-safe.

        :raises NonFiniteInputError: q is not finite.
        :raises UnreachablePoseError: the linkage cannot close at q.
        :raises SingularPoseError: :meth:`singularity` is at or below the threshold.
        """
        return self.forward_and_jacobian(q)[1]

    def forward_and_jacobian(self, q: Vec2) -> tuple[Vec2, Mat2]:
        """(p, J) in one closure solve.

        J is taken from the solved r = P − E0 (``_solve``), not from P − E0 recomputed from
        the rounded tip as in :meth:`forward_jacobian_and_rate` (the two may differ in the
        last bit). RT-safe.

        :raises NonFiniteInputError: q is not finite.
        :raises UnreachablePoseError: the linkage cannot close at q.
        :raises SingularPoseError: :meth:`singularity` is at or below the threshold.
        """
        q0 = q[0]
        q1 = q[1]
        e0x, e0y, ux, uy, rx, ry, cq0, sq0, cq1, sq1 = self._solve(q0, q1)
        w1x, w1y, c0, c1 = self._columns(rx, ry, ux, uy, cq0, sq0, cq1, sq1)
        j00, j01, j10, j11 = self._jacobian_checked(q0, q1, rx, ry, w1x, w1y, c0, c1)
        return (e0x + rx, e0y + ry), ((j00, j01), (j10, j11))

    def forward_jacobian_and_singularity(self, q: Vec2) -> tuple[Vec2, Mat2, float]:
        """(p, J, :meth:`singularity`) from one closure solve: the loop's call per cycle.

        p and J are those of :meth:`forward_and_jacobian`, the measure that of
        :meth:`singularity` (from w_i = P − E_i), each to the bit. RT-safe.

        :raises NonFiniteInputError: q is not finite.
        :raises UnreachablePoseError: the linkage cannot close at q.
        :raises SingularPoseError: :meth:`singularity` is at or below the threshold.
        """
        q0 = q[0]
        q1 = q[1]
        e0x, e0y, ux, uy, rx, ry, cq0, sq0, cq1, sq1 = self._solve(q0, q1)
        w1x, w1y, c0, c1 = self._columns(rx, ry, ux, uy, cq0, sq0, cq1, sq1)
        j00, j01, j10, j11 = self._jacobian_checked(q0, q1, rx, ry, w1x, w1y, c0, c1)
        px = e0x + rx
        py = e0y + ry
        s0x = px - e0x
        s0y = py - e0y
        s1x, s1y, d0, d1 = self._columns(s0x, s0y, ux, uy, cq0, sq0, cq1, sq1)
        conditioning = self._measure(s0x * s1y - s0y * s1x, d0, d1)
        return (px, py), ((j00, j01), (j10, j11)), conditioning

    def forward_jacobian_and_rate(self, q: Vec2) -> tuple[Vec2, Mat2, Quad2]:
        """(p, J, D) where D gives the velocity-product acceleration J̇(q, q̇) q̇.

        Twice differentiating w_i · w_i = b_i² with q̈ = 0 gives
        w_i · p̈ = −a_i q̇_i² (w_i · (cos q_i, sin q_i)) − |ẇ_i|², ẇ_i = J q̇ − a_i q̇_i t_i,
        t_i = (−sin q_i, cos q_i); both right-hand sides are quadratic forms in q̇, and
        J̇ q̇ = A⁻¹ (those forms). This is the Coriolis/centripetal term of a point mass at the
        tip (used by the plant's Lagrangian dynamics). Not used by the loop.

        :returns: p in m, J in m/rad, D in m/rad² (see :data:`Quad2`).
        :raises NonFiniteInputError: q is not finite.
        :raises UnreachablePoseError: the linkage cannot close at q.
        :raises SingularPoseError: :meth:`singularity` is at or below the threshold.
        """
        q0 = q[0]
        q1 = q[1]
        px, py, w0x, w0y, w1x, w1y, c0, c1, cq0, sq0, cq1, sq1 = self._close(q0, q1)
        j00, j01, j10, j11 = self._jacobian_checked(q0, q1, w0x, w0y, w1x, w1y, c0, c1)
        a0 = self._a0
        a1 = self._a1
        # u_i: the column of J minus the elbow velocity direction of its own joint.
        u0x = j00 + a0 * sq0
        u0y = j10 - a0 * cq0
        u1x = j01 + a1 * sq1
        u1y = j11 - a1 * cq1
        j0_sq = j00 * j00 + j10 * j10
        j1_sq = j01 * j01 + j11 * j11
        # Right-hand sides: rhs_i = k_i00 q̇0² + k_i01 q̇0 q̇1 + k_i11 q̇1².
        k000 = -(a0 * (w0x * cq0 + w0y * sq0) + u0x * u0x + u0y * u0y)
        k001 = -2.0 * (u0x * j01 + u0y * j11)
        k011 = -j1_sq
        k100 = -j0_sq
        k101 = -2.0 * (j00 * u1x + j10 * u1y)
        k111 = -(a1 * (w1x * cq1 + w1y * sq1) + u1x * u1x + u1y * u1y)
        inv = 1.0 / (w0x * w1y - w0y * w1x)
        ax0 = w1y * inv
        ax1 = -w0y * inv
        ay0 = -w1x * inv
        ay1 = w0x * inv
        rate = (
            (ax0 * k000 + ax1 * k100, ax0 * k001 + ax1 * k101, ax0 * k011 + ax1 * k111),
            (ay0 * k000 + ay1 * k100, ay0 * k001 + ay1 * k101, ay0 * k011 + ay1 * k111),
        )
        return (px, py), ((j00, j01), (j10, j11)), rate

    def singularity(self, q: Vec2) -> float:
        """Inverse condition number σ_min/σ_max of J at q, in [0, 1] (0: singular).

        Covers both kinds: type 1 (c_i = 0, a proximal and its distal link aligned) and type 2
        (det A = 0, the distal links collinear). Never raises for singularity.

        :raises NonFiniteInputError: q is not finite.
        :raises UnreachablePoseError: the linkage cannot close at q.
        """
        _, _, w0x, w0y, w1x, w1y, c0, c1, _, _, _, _ = self._close(q[0], q[1])
        return self._measure(w0x * w1y - w0y * w1x, c0, c1)

    def inverse(self, p: Vec2) -> Vec2:
        """Joint angles q in rad that put the tip at p (in m).

        Working mode: elbows outward, tip above the elbows. q_i = φ_i ± α_i with φ_i the
        direction of the ray from motor axis i to the tip (atan2, in (−π, π]) and α_i ∈ [0, π]
        the angle at the motor from the law of cosines, so q0 ∈ (−π, 2π] and q1 ∈ [−2π, π]:
        no wrap-around anywhere with the tip above the motor axes (y > 0), where the elbows
        point outward and down past ±180°.

        :raises NonFiniteInputError: p is not finite.
        :raises UnreachablePoseError: p is out of reach of a side, or reachable only in
            another assembly mode.
        :raises SingularPoseError: the pose's :meth:`singularity` is at or below the threshold.
        """
        x = p[0]
        y = p[1]
        _check_finite("tip position p", x, y)
        q0 = self._side_angle(x - self._bx0, y, self._a0, self._b0, 1.0)
        q1 = self._side_angle(x - self._bx1, y, self._a1, self._b1, -1.0)
        w0x = x - self._bx0 - self._a0 * math.cos(q0)
        w0y = y - self._a0 * math.sin(q0)
        w1x = x - self._bx1 - self._a1 * math.cos(q1)
        w1y = y - self._a1 * math.sin(q1)
        if w0x * w1y - w0y * w1x < 0.0:
            raise UnreachablePoseError(
                f"p = ({x!r}, {y!r}) is reachable with elbows outward only with the tip "
                "below the elbows (another assembly mode)"
            )
        c0 = self._a0 * (math.cos(q0) * w0y - math.sin(q0) * w0x)
        c1 = self._a1 * (math.cos(q1) * w1y - math.sin(q1) * w1x)
        self._jacobian_checked(q0, q1, w0x, w0y, w1x, w1y, c0, c1)
        return q0, q1

    @staticmethod
    def _side_angle(dx: float, dy: float, a: float, b: float, outward: float) -> float:
        """Angle of one proximal link reaching (dx, dy) from its motor axis.

        :param outward: +1 to turn the elbow counter-clockwise of the ray to the tip, −1 clockwise.
        """
        rho_sq = dx * dx + dy * dy
        rho = math.sqrt(rho_sq)
        if rho == 0.0:
            raise UnreachablePoseError("the tip cannot sit on a motor axis")
        cos_alpha = (a * a + rho_sq - b * b) / (2.0 * a * rho)
        if not -1.0 <= cos_alpha <= 1.0:
            raise UnreachablePoseError(
                f"tip {rho!r} m from a motor axis is out of reach of links {a!r} m and {b!r} m"
            )
        return math.atan2(dy, dx) + outward * math.acos(cos_alpha)


class Serial2Link:
    """Kinematics of a planar serial 2-link arm with its shoulder at the origin.

    q0 is the angle of link 1 from +x, q1 the angle of link 2 relative to link 1 (the usual
    convention), both counter-clockwise positive. J = [[−l1 s0 − l2 s01, −l2 s01],
    [l1 c0 + l2 c01, l2 c01]], det J = l1 l2 sin q1: the only singularity is the stretched or
    folded arm.

    :param l1: length of link 1, m (> 0).
    :param l2: length of link 2, m (> 0).
    :param elbow: working mode of :meth:`inverse`: ``"up"`` puts the elbow counter-clockwise
        of the ray from the shoulder to the tip (q1 ≤ 0; above it for a tip at +x),
        ``"down"`` clockwise (q1 ≥ 0).
    :param singular_threshold: poses whose :meth:`singularity` is at or below this value
        raise :class:`SingularPoseError`; in (0, 1).
    :raises ParameterError: a length is not positive, ``elbow`` is neither ``"up"`` nor
        ``"down"``, or the threshold is outside (0, 1).
    """

    __slots__ = ("_elbow_sign", "_g_min", "elbow", "l1", "l2", "singular_threshold")

    def __init__(
        self,
        l1: float,
        l2: float,
        elbow: str = "up",
        singular_threshold: float = DEFAULT_SINGULAR_THRESHOLD,
    ) -> None:
        self.l1 = _check_length("l1", l1)
        self.l2 = _check_length("l2", l2)
        if elbow not in ("up", "down"):
            raise ParameterError(f"elbow must be 'up' or 'down', got {elbow!r}")
        self.elbow = elbow
        self._elbow_sign = -1.0 if elbow == "up" else 1.0
        self.singular_threshold = _check_threshold(singular_threshold)
        self._g_min = _g_of(self.singular_threshold)

    def __repr__(self) -> str:
        return (
            f"Serial2Link({self.l1!r}, {self.l2!r}, elbow={self.elbow!r}, "
            f"singular_threshold={self.singular_threshold!r})"
        )

    def forward(self, q: Vec2) -> Vec2:
        """End-effector position p = (x, y) in m from joint angles q in rad.

        RT-safe.

        :raises NonFiniteInputError: q is not finite.
        """
        q0 = q[0]
        q1 = q[1]
        _check_finite("joint angles q", q0, q1)
        q01 = q0 + q1
        return (
            self.l1 * math.cos(q0) + self.l2 * math.cos(q01),
            self.l1 * math.sin(q0) + self.l2 * math.sin(q01),
        )

    def jacobian(self, q: Vec2) -> Mat2:
        """Analytic J = ∂p/∂q in m/rad.

        RT-safe.

        :raises NonFiniteInputError: q is not finite.
        :raises SingularPoseError: :meth:`singularity` is at or below the threshold.
        """
        return self.forward_and_jacobian(q)[1]

    def forward_and_jacobian(self, q: Vec2) -> tuple[Vec2, Mat2]:
        """(p, J) in one call. RT-safe.

        :raises NonFiniteInputError: q is not finite.
        :raises SingularPoseError: :meth:`singularity` is at or below the threshold.
        """
        q0 = q[0]
        q1 = q[1]
        _check_finite("joint angles q", q0, q1)
        q01 = q0 + q1
        x1 = self.l1 * math.cos(q0)
        y1 = self.l1 * math.sin(q0)
        x2 = self.l2 * math.cos(q01)
        y2 = self.l2 * math.sin(q01)
        j00 = -y1 - y2
        j01 = -y2
        j10 = x1 + x2
        j11 = x2
        frob = j00 * j00 + j01 * j01 + j10 * j10 + j11 * j11
        if 2.0 * abs(j00 * j11 - j01 * j10) <= self._g_min * frob:
            raise SingularPoseError(
                f"serial arm pose q = ({q0!r}, {q1!r}) is singular: measure "
                f"{_inverse_condition(j00, j01, j10, j11)!r} <= threshold "
                f"{self.singular_threshold!r}"
            )
        return (x1 + x2, y1 + y2), ((j00, j01), (j10, j11))

    def forward_jacobian_and_singularity(self, q: Vec2) -> tuple[Vec2, Mat2, float]:
        """(p, J, :meth:`singularity`) in one call: the same values and errors as
        :meth:`forward_and_jacobian` followed by :meth:`singularity`. RT-safe.

        :raises NonFiniteInputError: q is not finite.
        :raises SingularPoseError: :meth:`singularity` is at or below the threshold.
        """
        p, J = self.forward_and_jacobian(q)
        (j00, j01), (j10, j11) = J
        return p, J, _inverse_condition(j00, j01, j10, j11)

    def singularity(self, q: Vec2) -> float:
        """Inverse condition number σ_min/σ_max of J at q, in [0, 1] (0: singular).

        :raises NonFiniteInputError: q is not finite.
        """
        q0 = q[0]
        q1 = q[1]
        _check_finite("joint angles q", q0, q1)
        q01 = q0 + q1
        y1 = self.l1 * math.sin(q0)
        x2 = self.l2 * math.cos(q01)
        y2 = self.l2 * math.sin(q01)
        return _inverse_condition(-y1 - y2, -y2, self.l1 * math.cos(q0) + x2, x2)

    def inverse(self, p: Vec2) -> Vec2:
        """Joint angles q in rad (q0 wrapped to (−π, π], q1 in [−π, π]) that put the tip at p.

        :raises NonFiniteInputError: p is not finite.
        :raises UnreachablePoseError: |p| is outside [|l1 − l2|, l1 + l2].
        :raises SingularPoseError: the pose's :meth:`singularity` is at or below the threshold.
        """
        x = p[0]
        y = p[1]
        _check_finite("tip position p", x, y)
        l1 = self.l1
        l2 = self.l2
        cos_q1 = (x * x + y * y - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
        if not -1.0 <= cos_q1 <= 1.0:
            raise UnreachablePoseError(
                f"p = ({x!r}, {y!r}) is {math.hypot(x, y)!r} m from the shoulder, out of "
                f"reach of links {l1!r} m and {l2!r} m"
            )
        q1 = self._elbow_sign * math.acos(cos_q1)
        q0 = _wrap(math.atan2(y, x) - math.atan2(l2 * math.sin(q1), l1 + l2 * cos_q1))
        self.forward_and_jacobian((q0, q1))
        return q0, q1


PAPER_FIVE_BAR = FiveBarGeometry(base_separation=0.30, proximal=(0.60, 0.60), distal=(0.90, 0.90))
"""Default geometry for the paper's robot (Section IV, Fig. 6; the paper gives no dimensions).

Chosen so that about :data:`PAPER_CENTER` the figure-eight (A_x = 0.25 m, A_y = 0.15 m) is well
inside the working mode and well conditioned (singularity ≥ 0.74 along it), 40 N at the tip
needs at most 28 N·m per joint, and, as Section III-E asks of F = 40 N ("so as to overcome the
joint friction and link inertia"), the tip force that moves both joints against 10 N·m of
friction each stays below 28 N in every direction. Figures in docs/plant.md.
"""

PAPER_CENTER: Vec2 = (0.0, 1.0)
"""Centre of the figure-eight for :data:`PAPER_FIVE_BAR`, m."""
