"""Proxy-based sliding mode control (PSMC), the discrete-time law of the paper.

One law for any dimension n: eq. 23 (scalar) is eq. 29 with n = 1. A step solves
the algebraic constraints of eq. 18 in closed form:

- eq. 29a: σ(k) = p_d(k) − p(k) + H (v_d(k) − v(k))  (the paper's 29a writes s(k); it is
  the σ(k) of eq. 23a, not the proxy's sliding variable s(k) of eq. 24)
- eq. 29b: f*(k) = c_s σ(k) + L a(k−1) + c_∇a ∇a(k−1)
- eq. 31:  f(k) = κ f*(k), κ the largest value in [0, 1] with κ f* in the allowable set
- eq. 29d: a(k) = ((B + KT) a(k−1) + B ∇a(k−1) + T² f(k)) / (B + KT + LT²)

Allowable sets (eq. 31) compose: :class:`NormBall` (eq. 29c), :class:`JointTorqueBox`
(eq. 30, one limit per joint) and :class:`Intersection` (κ = min of the members' κ).
Because τ = Jᵀ f is linear in f, f = κ f* gives τ = κ τ*: no J⁻ᵀ is needed.

The module is pure: no I/O, no clock, no globals. :meth:`Psmc.step` is RT-safe (it
allocates only its result tuples) and is tuned for the 1 kHz loop: the common 2-D
case (n = 2, J 2×2) runs an unrolled kernel that performs exactly the floating-point
operations of the generic kernel, in the same order, so both give bit-identical
results (tests/test_control.py checks this).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from numbers import Real
from operator import le as _le
from typing import NamedTuple

from psmc_hil.errors import NonFiniteInputError, ParameterError

__all__ = [
    "AllowableSet",
    "Intersection",
    "JointTorqueBox",
    "NormBall",
    "Psmc",
    "PsmcOutput",
    "PsmcParams",
    "PsmcState",
]

_isfinite = math.isfinite

#: Relative step by which κ is first shrunk when rounding in τ = Jᵀ(κ f*) pushes a
#: component just over its limit; doubled on every retry (see ``_fit_into``).
_SHRINK_START = 2.0**-52

Vector = tuple[float, ...]
Matrix = Sequence[Sequence[float]]


def _finite_real(name: str, value: object) -> float:
    """Return *value* as a float, or raise :class:`ParameterError` naming *name*."""
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ParameterError(f"{name} must be a real number, got {value!r}")
    number = float(value)
    if not _isfinite(number):
        raise ParameterError(f"{name} must be finite, got {number!r}")
    return number


def _positive(name: str, value: object) -> float:
    number = _finite_real(name, value)
    if not number > 0.0:
        raise ParameterError(f"{name} must be > 0, got {number!r}")
    return number


def _non_negative(name: str, value: object) -> float:
    number = _finite_real(name, value)
    if not number >= 0.0:
        raise ParameterError(f"{name} must be >= 0, got {number!r}")
    return number


@dataclass(frozen=True, slots=True)
class PsmcParams:
    """Gains of the PID-type virtual coupling and the sliding-mode time constant (Table I).

    :param K: proportional gain of the virtual coupling, N/m, > 0
    :param B: derivative gain of the virtual coupling, N·s/m, >= 0
    :param L: integral gain of the virtual coupling, N/(m·s), >= 0
    :param H: time constant of the sliding surface s = e + H ė (eq. 24), s, >= 0
    :param T: sampling period, s, > 0
    :raises ParameterError: a value is not a finite real number or is out of its domain;
        the message names the parameter.
    """

    K: float
    B: float
    L: float
    H: float
    T: float

    def __post_init__(self) -> None:
        # Normalised to float so that ints and numpy scalars behave identically downstream.
        object.__setattr__(self, "K", _positive("K", self.K))
        object.__setattr__(self, "B", _non_negative("B", self.B))
        object.__setattr__(self, "L", _non_negative("L", self.L))
        object.__setattr__(self, "H", _non_negative("H", self.H))
        object.__setattr__(self, "T", _positive("T", self.T))


class _Coefficients(NamedTuple):
    """Constants of eq. 29b and 29d for one parameter set, computed once.

    A NamedTuple so that the hot path unpacks all of them in one operation.
    Eq. 29d is applied in its increment form, which is the same equation rearranged
    (subtract a(k−1) from both sides):
    ∇a(k) = (B ∇a(k−1) + T² f(k) − L T² a(k−1)) / D, a(k) = a(k−1) + ∇a(k),
    so that ∇a(k) does not inherit the rounding error of the (larger) integral a.
    """

    H: float
    L: float
    c_s: float  # (B + KT + LT²) / (H + T)            eq. 29b, factor of σ(k)
    c_da: float  # ((K + LT) H − B) / ((H + T) T)     eq. 29b, factor of ∇a(k−1)
    e_a: float  # −L T² / D                           eq. 29d, factor of a(k−1) in ∇a(k)
    d_da: float  # B / D                              eq. 29d, factor of ∇a(k−1)
    d_f: float  # T² / D                              eq. 29d, factor of f(k)

    @classmethod
    def of(cls, params: PsmcParams) -> _Coefficients:
        K, B, L, H, T = params.K, params.B, params.L, params.H, params.T
        D = B + K * T + L * T * T
        return cls(
            H=H,
            L=L,
            c_s=D / (H + T),
            c_da=((K + L * T) * H - B) / ((H + T) * T),
            e_a=-(L * T * T) / D,
            d_da=B / D,
            d_f=(T * T) / D,
        )


class AllowableSet(ABC):
    """A set 𝓕 of allowable forces (eq. 31), star-shaped around f = 0.

    Implementations answer two questions about a candidate force f and its joint
    torque τ = Jᵀ f; both are RT-safe and pure.
    """

    __slots__ = ()

    @abstractmethod
    def kappa(self, f_star: Sequence[float], tau_star: Sequence[float]) -> float:
        """Largest κ in [0, 1] with κ f* in the set (eq. 31).

        :param f_star: unconstrained Cartesian force f*, N (n entries)
        :param tau_star: its joint torque τ* = Jᵀ f*, N·m (m entries)
        :returns: κ in [0, 1]; exactly 1.0 when f* is in the set
        :raises ParameterError: the vectors do not fit the set (wrong number of joints)
        """

    @abstractmethod
    def contains(self, f: Sequence[float], tau: Sequence[float]) -> bool:
        """Whether f (with τ = Jᵀ f) is in the set, evaluated exactly as computed.

        :param f: Cartesian force, N
        :param tau: joint torque Jᵀ f, N·m
        :raises ParameterError: the vectors do not fit the set (wrong number of joints)
        """


class NormBall(AllowableSet):
    """𝓕 = {f : ‖f‖₂ ≤ F}, the Cartesian force limit of eq. 29c.

    :param F: force limit, N, finite and > 0
    :raises ParameterError: F is out of its domain
    """

    __slots__ = ("F",)

    def __init__(self, F: float) -> None:
        self.F: float = _positive("F", F)

    def kappa(self, f_star: Sequence[float], tau_star: Sequence[float]) -> float:
        norm = math.hypot(*f_star)
        F = self.F
        return F / norm if norm > F else 1.0

    def contains(self, f: Sequence[float], tau: Sequence[float]) -> bool:
        return math.hypot(*f) <= self.F

    def __repr__(self) -> str:
        return f"NormBall(F={self.F!r})"


class JointTorqueBox(AllowableSet):
    """𝓕 = {f : |(Jᵀ f)_i| ≤ Fτ_i for every joint i}, the joint torque limit of eq. 30.

    One limit per joint, in Jacobian column order; the limits may differ. With equal
    limits this is eq. 30b: κ = min(1, Fτ / ‖τ*‖∞).

    :param limits: Fτ_i, N·m, each finite and > 0; at least one
    :raises ParameterError: no limit given, or a limit is out of its domain
    """

    __slots__ = ("limits",)

    def __init__(self, limits: Sequence[float]) -> None:
        values = tuple(limits)
        if not values:
            raise ParameterError("limits must name at least one joint torque limit")
        self.limits: Vector = tuple(_positive(f"limits[{i}]", x) for i, x in enumerate(values))

    def kappa(self, f_star: Sequence[float], tau_star: Sequence[float]) -> float:
        limits = self.limits
        if len(tau_star) != len(limits):
            raise self._mismatch(tau_star)
        kappa = 1.0
        # Lengths are checked above; zip's strict= keyword would double the cost of this call.
        for tau, limit in zip(tau_star, limits):  # noqa: B905
            magnitude = abs(tau)
            if magnitude > limit:
                ratio = limit / magnitude
                if ratio < kappa:
                    kappa = ratio
        return kappa

    def contains(self, f: Sequence[float], tau: Sequence[float]) -> bool:
        limits = self.limits
        if len(tau) != len(limits):
            raise self._mismatch(tau)
        return all(map(_le, map(abs, tau), limits))

    def _mismatch(self, tau: Sequence[float]) -> ParameterError:
        return ParameterError(
            f"tau has {len(tau)} entries but JointTorqueBox has {len(self.limits)} limits"
        )

    def __repr__(self) -> str:
        return f"JointTorqueBox(limits={self.limits!r})"


class Intersection(AllowableSet):
    """The intersection of allowable sets (eq. 31): κ = min of the members' κ.

    Nested intersections are flattened.

    :param sets: at least one allowable set
    :raises ParameterError: no set given, or a member is not an :class:`AllowableSet`
    """

    __slots__ = ("sets",)

    def __init__(self, *sets: AllowableSet) -> None:
        if not sets:
            raise ParameterError("Intersection needs at least one allowable set")
        members: list[AllowableSet] = []
        for i, member in enumerate(sets):
            if isinstance(member, Intersection):
                members.extend(member.sets)
            elif isinstance(member, AllowableSet):
                members.append(member)
            else:
                raise ParameterError(f"sets[{i}] must be an AllowableSet, got {member!r}")
        self.sets: tuple[AllowableSet, ...] = tuple(members)

    def kappa(self, f_star: Sequence[float], tau_star: Sequence[float]) -> float:
        return min([member.kappa(f_star, tau_star) for member in self.sets])

    def contains(self, f: Sequence[float], tau: Sequence[float]) -> bool:
        return all(member.contains(f, tau) for member in self.sets)

    def __repr__(self) -> str:
        return f"Intersection{self.sets!r}"


@dataclass(frozen=True, slots=True)
class PsmcState:
    """Controller memory between steps: a(k−1) and ∇a(k−1) = a(k−1) − a(k−2).

    a = ∫(p_s − p) dt (eq. 16) is the time integral of the proxy-to-position offset,
    so ∇a/T is that offset, m; a is in m·s, ∇a in m·s.
    """

    a: Vector
    da: Vector


@dataclass(frozen=True, slots=True)
class PsmcOutput:
    """Result of one step: what the actuators get and what the log needs.

    :ivar f_star: unconstrained force f*(k) of eq. 29b, N (n entries)
    :ivar f: allowable force f(k) = κ f*(k) of eq. 31, N (n entries)
    :ivar kappa: scale factor κ in [0, 1]; 1.0 when f* is allowable (sliding mode)
    :ivar tau_star: joint torque τ*(k) = Jᵀ f*(k), N·m (m entries)
    :ivar tau: joint torque τ(k) = Jᵀ f(k) to command, N·m (m entries)
    :ivar state: the new state a(k), ∇a(k)
    """

    f_star: Vector
    f: Vector
    kappa: float
    tau_star: Vector
    tau: Vector
    state: PsmcState


# Frozen dataclasses set each field through object.__setattr__, which costs about
# 0.3 µs per field on CPython 3.11 and would dominate a 2-D step. The output is built
# by writing the slots directly instead; the result is the same frozen object
# (tests/test_control.py compares it field by field with a normally built one).
_new_object = object.__new__
_set_state_a = PsmcState.__dict__["a"].__set__
_set_state_da = PsmcState.__dict__["da"].__set__
_set_out_f_star = PsmcOutput.__dict__["f_star"].__set__
_set_out_f = PsmcOutput.__dict__["f"].__set__
_set_out_kappa = PsmcOutput.__dict__["kappa"].__set__
_set_out_tau_star = PsmcOutput.__dict__["tau_star"].__set__
_set_out_tau = PsmcOutput.__dict__["tau"].__set__
_set_out_state = PsmcOutput.__dict__["state"].__set__


def _make_output(
    f_star: Vector, f: Vector, kappa: float, tau_star: Vector, tau: Vector, a: Vector, da: Vector
) -> PsmcOutput:
    """``PsmcOutput(f_star, f, kappa, tau_star, tau, PsmcState(a, da))``, three times faster."""
    state = _new_object(PsmcState)
    _set_state_a(state, a)
    _set_state_da(state, da)
    out = _new_object(PsmcOutput)
    _set_out_f_star(out, f_star)
    _set_out_f(out, f)
    _set_out_kappa(out, kappa)
    _set_out_tau_star(out, tau_star)
    _set_out_tau(out, tau)
    _set_out_state(out, state)
    return out


class Psmc:
    """The PSMC law of eq. 29 with the allowable set of eq. 31, for n Cartesian axes.

    :param params: gains and period
    :param allowable: the allowable force set, or None for F → ∞ (no limit)
    :param n: number of Cartesian axes (length of p, v, p_d, v_d; rows of J), >= 1
    :raises ParameterError: *params* or *allowable* has the wrong type, or n < 1
    """

    __slots__ = ("_allowable", "_c", "_n", "_params")

    def __init__(self, params: PsmcParams, allowable: AllowableSet | None, n: int) -> None:
        if not isinstance(params, PsmcParams):
            raise ParameterError(f"params must be PsmcParams, got {params!r}")
        if allowable is not None and not isinstance(allowable, AllowableSet):
            raise ParameterError(f"allowable must be an AllowableSet or None, got {allowable!r}")
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ParameterError(f"n must be an integer >= 1, got {n!r}")
        self._params = params
        self._allowable = allowable
        self._n = n
        self._c = _Coefficients.of(params)

    @property
    def params(self) -> PsmcParams:
        """The parameter set the coefficients were computed from."""
        return self._params

    @property
    def allowable(self) -> AllowableSet | None:
        """The allowable force set (None: unlimited)."""
        return self._allowable

    @property
    def n(self) -> int:
        """Number of Cartesian axes."""
        return self._n

    def reset(self) -> PsmcState:
        """The start state: the proxy on the measured position, a = ∇a = 0.

        Use it at start and after every fault (restart without a jump of the proxy).
        RT-safe.
        """
        zeros = (0.0,) * self._n
        return PsmcState(zeros, zeros)

    def step(
        self,
        state: PsmcState,
        p: Sequence[float],
        v: Sequence[float],
        p_d: Sequence[float],
        v_d: Sequence[float],
        J: Matrix,
    ) -> PsmcOutput:
        """One control step k: eq. 29a, 29b, 31 (with τ = Jᵀ f) and 29d.

        RT-safe and pure: the result depends only on the arguments and the parameters.

        :param state: a(k−1), ∇a(k−1) (from :meth:`reset` or the previous output)
        :param p: measured position p(k), m (n entries)
        :param v: measured velocity v(k), m/s (n entries)
        :param p_d: desired position p_d(k), m (n entries)
        :param v_d: desired velocity v_d(k), m/s (n entries)
        :param J: Jacobian ∂p/∂q, n rows of m entries, m/rad
        :returns: f*, f, κ, τ*, τ and the new state
        :raises NonFiniteInputError: an input or state entry is NaN or infinite, or f*/τ*
            overflow; nothing is produced and *state* stays valid for the next call
        :raises ParameterError: a vector has the wrong length, J is ragged, or J has a
            different number of columns than the allowable set has joints
        """
        if self._n == 2:
            try:
                p0, p1 = p
                v0, v1 = v
                pd0, pd1 = p_d
                vd0, vd1 = v_d
                a0, a1 = state.a
                da0, da1 = state.da
                (j00, j01), (j10, j11) = J
            except (ValueError, TypeError):
                # Not 2×2 (or not unpackable): the generic kernel serves it or names the fault.
                return self._step_nd(state, p, v, p_d, v_d, J)
            if not _isfinite(
                p0
                + p1
                + v0
                + v1
                + pd0
                + pd1
                + vd0
                + vd1
                + a0
                + a1
                + da0
                + da1
                + j00
                + j01
                + j10
                + j11
            ):
                _check_inputs_finite(state, p, v, p_d, v_d, J)
            H, L, c_s, c_da, e_a, d_da, d_f = self._c
            fs0 = c_s * (pd0 - p0 + H * (vd0 - v0)) + L * a0 + c_da * da0
            fs1 = c_s * (pd1 - p1 + H * (vd1 - v1)) + L * a1 + c_da * da1
            ts0 = j00 * fs0 + j10 * fs1
            ts1 = j01 * fs0 + j11 * fs1
            if not _isfinite(fs0 + fs1 + ts0 + ts1):
                _check_finite("f_star", (fs0, fs1))
                _check_finite("tau_star", (ts0, ts1))
            f_star = (fs0, fs1)
            tau_star = (ts0, ts1)
            allowable = self._allowable
            kappa = 1.0 if allowable is None else allowable.kappa(f_star, tau_star)
            if kappa < 1.0 and allowable is not None:
                f0 = kappa * fs0
                f1 = kappa * fs1
                f: Vector = (f0, f1)
                tau: Vector = (j00 * f0 + j10 * f1, j01 * f0 + j11 * f1)
                if not allowable.contains(f, tau):
                    kappa, f, tau = _fit_into_2d(allowable, kappa, f_star, j00, j01, j10, j11)
                    f0, f1 = f
            else:
                f0, f1 = f = f_star
                tau = tau_star
            dn0 = e_a * a0 + d_da * da0 + d_f * f0
            dn1 = e_a * a1 + d_da * da1 + d_f * f1
            return _make_output(f_star, f, kappa, tau_star, tau, (a0 + dn0, a1 + dn1), (dn0, dn1))
        return self._step_nd(state, p, v, p_d, v_d, J)

    def _step_nd(
        self,
        state: PsmcState,
        p: Sequence[float],
        v: Sequence[float],
        p_d: Sequence[float],
        v_d: Sequence[float],
        J: Matrix,
    ) -> PsmcOutput:
        """Generic kernel of :meth:`step` for any n and m (same operations, same order)."""
        n = self._n
        p = _vector("p", p, n)
        v = _vector("v", v, n)
        p_d = _vector("p_d", p_d, n)
        v_d = _vector("v_d", v_d, n)
        a = _vector("state.a", state.a, n)
        da = _vector("state.da", state.da, n)
        rows = _matrix(J, n)
        _check_inputs_finite(state, p, v, p_d, v_d, rows)
        H, L, c_s, c_da, e_a, d_da, d_f = self._c
        f_star = tuple(
            [
                c_s * (pdi - pi + H * (vdi - vi)) + L * ai + c_da * dai
                for pi, vi, pdi, vdi, ai, dai in zip(p, v, p_d, v_d, a, da, strict=True)
            ]
        )
        tau_star = _transpose_times(rows, f_star)
        _check_finite("f_star", f_star)
        _check_finite("tau_star", tau_star)
        allowable = self._allowable
        kappa = 1.0 if allowable is None else allowable.kappa(f_star, tau_star)
        if kappa < 1.0 and allowable is not None:
            kappa, f, tau = _fit_into(allowable, kappa, f_star, rows)
        else:
            f, tau = f_star, tau_star
        dn = tuple([e_a * ai + d_da * dai + d_f * fi for ai, dai, fi in zip(a, da, f, strict=True)])
        a_new = tuple([ai + dni for ai, dni in zip(a, dn, strict=True)])
        return _make_output(f_star, f, kappa, tau_star, tau, a_new, dn)

    def __repr__(self) -> str:
        return f"Psmc({self._params!r}, {self._allowable!r}, n={self._n})"


def _fit_into(
    allowable: AllowableSet, kappa: float, f_star: Vector, J: Matrix
) -> tuple[float, Vector, Vector]:
    """f = κ f*, τ = Jᵀ f, with κ shrunk until the *computed* f and τ are in the set.

    κ from :meth:`AllowableSet.kappa` is exact in real numbers, but rounding in κ f*
    and Jᵀ f can put a component a few ulps over its limit. Each retry shrinks κ by a
    relative step that doubles (2⁻⁵², 2⁻⁵¹, …), so a rounding excess is removed in one
    or two retries, and the loop ends by κ = 0 (f = 0 is in every set) at the latest.
    """
    shrink = _SHRINK_START
    while True:
        f = tuple([kappa * x for x in f_star])
        tau = _transpose_times(J, f)
        if allowable.contains(f, tau) or kappa == 0.0:
            return kappa, f, tau
        kappa = kappa * (1.0 - shrink) if shrink < 1.0 else 0.0
        shrink *= 2.0


def _fit_into_2d(
    allowable: AllowableSet,
    kappa: float,
    f_star: tuple[float, float],
    j00: float,
    j01: float,
    j10: float,
    j11: float,
) -> tuple[float, Vector, Vector]:
    """:func:`_fit_into` for n = m = 2 after its first try failed (same operations, order)."""
    fs0, fs1 = f_star
    shrink = _SHRINK_START
    while True:
        kappa = kappa * (1.0 - shrink) if shrink < 1.0 else 0.0
        shrink *= 2.0
        f0 = kappa * fs0
        f1 = kappa * fs1
        f = (f0, f1)
        tau = (j00 * f0 + j10 * f1, j01 * f0 + j11 * f1)
        if allowable.contains(f, tau) or kappa == 0.0:
            return kappa, f, tau


def _transpose_times(J: Matrix, x: Sequence[float]) -> Vector:
    """Jᵀ x, each entry accumulated row by row: τ_j = ((J_0j x_0 + J_1j x_1) + …)."""
    rows = iter(J)
    first = next(rows)
    x0 = x[0]
    acc = [jij * x0 for jij in first]
    for i, row in enumerate(rows, start=1):
        xi = x[i]
        acc = [t + jij * xi for t, jij in zip(acc, row, strict=True)]
    return tuple(acc)


def _vector(name: str, value: Sequence[float], n: int) -> Vector:
    try:
        vector = tuple(value)
    except TypeError:
        raise ParameterError(f"{name} must be a sequence of {n} numbers, got {value!r}") from None
    if len(vector) != n:
        raise ParameterError(f"{name} has {len(vector)} entries, expected {n}")
    return vector


def _matrix(J: Matrix, n: int) -> tuple[Vector, ...]:
    try:
        rows = tuple(tuple(row) for row in J)
    except TypeError:
        raise ParameterError(f"J must be {n} rows of numbers, got {J!r}") from None
    if len(rows) != n:
        raise ParameterError(f"J has {len(rows)} rows, expected {n}")
    m = len(rows[0])
    if m == 0:
        raise ParameterError("J has no columns")
    for i, row in enumerate(rows):
        if len(row) != m:
            raise ParameterError(f"J is ragged: row 0 has {m} entries, row {i} has {len(row)}")
    return rows


def _check_finite(name: str, values: Sequence[float]) -> None:
    for i, x in enumerate(values):
        if not _isfinite(x):
            raise NonFiniteInputError(f"{name}[{i}] is {x!r}")


def _check_inputs_finite(
    state: PsmcState,
    p: Sequence[float],
    v: Sequence[float],
    p_d: Sequence[float],
    v_d: Sequence[float],
    J: Matrix,
) -> None:
    """Raise :class:`NonFiniteInputError` naming the first NaN/inf entry, if any."""
    _check_finite("p", p)
    _check_finite("v", v)
    _check_finite("p_d", p_d)
    _check_finite("v_d", v_d)
    for i, row in enumerate(J):
        _check_finite(f"J[{i}]", row)
    _check_finite("state.a", state.a)
    _check_finite("state.da", state.da)
