"""The update step of one cycle: feedback in, torques and the cycle's state out (no I/O, no clock).

:class:`PsmcCycle` turns one cycle's joint feedback into the torques to command and fills the
cycle's :class:`~psmc_hil.log.records.CycleRecord`:

1. the encoder bookkeeping: each joint's last fresh angle and its cycle; a fresh angle is
   checked against it (the encoder-jump watchdog, over the real gap when cycles were skipped);
2. forward kinematics and the Jacobian of q, once every joint has reported (before that there
   is no measured pose to control); the conditioning watchdog;
3. v and v_d by the backward difference of p and p_d (the paper, Sec. IV), over the real gap;
4. the law (eq. 29 with the allowable set of eq. 30/31) through :class:`LawRun`, which holds
   the one rule for when the law restarts from its reset state.

Trips come back as values (:class:`~psmc_hil.watchdogs.Trip`); the loop sequences them.
``replay --verify`` and the test fixtures step the law through the same :class:`LawRun`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

from psmc_hil.control import Psmc, PsmcOutput, PsmcState
from psmc_hil.errors import KinematicsError, NonFiniteInputError, SingularPoseError
from psmc_hil.log.records import CycleRecord
from psmc_hil.log.schemas import CycleFlag
from psmc_hil.watchdogs import Trip, Watchdogs

# The cycle flags as plain ints: OR-ing IntFlag members runs enum.py's Python code each time.
_FEEDBACK_MISSING = int(CycleFlag.FEEDBACK_MISSING)
_SATURATED = int(CycleFlag.SATURATED)
_DRIVES_NOT_ENABLED = int(CycleFlag.DRIVES_NOT_ENABLED)

Vector = tuple[float, ...]
Jacobian = tuple[tuple[float, float], tuple[float, float]]


def difference(x: Vector, x_prev: Vector, dt: float) -> Vector:
    """``(x − x_prev) / dt`` per axis: the backward difference of the paper (Sec. IV).

    :raises ValueError: the two have different lengths.
    """
    if len(x) == 2 and len(x_prev) == 2:  # the planar case, without a comprehension
        return (x[0] - x_prev[0]) / dt, (x[1] - x_prev[1]) / dt
    return tuple([(a - b) / dt for a, b in zip(x, x_prev, strict=True)])


class Kinematics(Protocol):
    """What the update needs of ``psmc_hil.kinematics`` (FiveBar, Serial2Link)."""

    def forward_jacobian_and_singularity(
        self, q: Sequence[float]
    ) -> tuple[tuple[float, float], Jacobian, float]: ...


class Trajectory(Protocol):
    """What the update needs of a trajectory: p_d(t); v_d is its backward difference."""

    def position(self, t: float) -> tuple[float, ...]: ...


class Feedback(Protocol):
    """One cycle's joint feedback (``drivers.cia402.drive.FeedbackSnapshot``)."""

    @property
    def q(self) -> tuple[float, ...]: ...

    @property
    def fresh(self) -> Sequence[bool]: ...

    @property
    def complete(self) -> bool: ...

    @property
    def voltage(self) -> bool: ...

    @property
    def statusword(self) -> Sequence[int]: ...

    @property
    def position_raw(self) -> Sequence[int]: ...

    @property
    def torque_actual_raw(self) -> Sequence[int]: ...


class LawRun:
    """The law's state between cycles, and the one rule for when it restarts.

    The law starts from :meth:`Psmc.reset <psmc_hil.control.Psmc.reset>` (a = ∇a = 0, the
    proxy on the measured position) in the first cycle it runs, and again in the first cycle
    it runs after one in which it did not (:meth:`idle`: drives not enabled, or no pose yet).
    """

    __slots__ = ("_law", "_need_reset", "reset_now", "state")

    def __init__(self, law: Psmc) -> None:
        self._law = law
        #: a(k−1), ∇a(k−1): the state the next step continues from.
        self.state: PsmcState = law.reset()
        self._need_reset = True
        #: the last :meth:`step` restarted the law.
        self.reset_now = False

    def idle(self) -> None:
        """This cycle the law does not run: the next step restarts it; the state is held."""
        self._need_reset = True
        self.reset_now = False

    def resume(self, state: PsmcState) -> None:
        """Continue from ``state`` unless the next step restarts (replay: the logged a(k−1))."""
        self.state = state

    def step(
        self, p: Vector, v: Vector, p_d: Vector, v_d: Vector, J: Sequence[Sequence[float]]
    ) -> PsmcOutput:
        """One law step (eq. 29, 31) from the held state, or from reset when the rule says so.

        :raises NonFiniteInputError: an input is NaN or infinite (the state is not advanced).
        """
        if self._need_reset:
            self.state = self._law.reset()
            self._need_reset = False
            self.reset_now = True
        else:
            self.reset_now = False
        out = self._law.step(self.state, p, v, p_d, v_d, J)
        self.state = out.state
        return out


class PsmcCycle:
    """The update step: one cycle's feedback → torques, the cycle's record and its flags.

    :param law: the PSMC law (n Cartesian axes).
    :param kinematics: forward kinematics, Jacobian and conditioning of q.
    :param trajectory: p_d(t).
    :param watchdogs: the encoder-jump and conditioning checks (their limits).
    :param joint_names: joint names, in Jacobian column order (for trip texts).
    :param record: the record this step fills (n Cartesian axes, m joints).
    :param t0: experiment time of cycle 0, s.
    :param period_s: T, s.
    """

    __slots__ = (
        "_T",
        "_check",
        "_gap",
        "_k_last",
        "_k_prev",
        "_k_prev_d",
        "_kin",
        "_p_d_prev",
        "_p_prev",
        "_q_last",
        "_t0",
        "_traj",
        "_wd",
        "_zero_tau",
        "joint_names",
        "joint_names",
        "law",
        "record",
    )

    def __init__(
        self,
        law: Psmc,
        kinematics: Kinematics,
        trajectory: Trajectory,
        watchdogs: Watchdogs,
        joint_names: Sequence[str],
        record: CycleRecord,
        t0: float,
        period_s: float,
    ) -> None:
        m = len(joint_names)
        self.law = LawRun(law)
        self.record = record
        self._kin = kinematics
        self._traj = trajectory
        self._wd = watchdogs
        self.joint_names = tuple(joint_names)
        self._t0 = t0
        self._T = period_s
        self._q_last = [0.0] * m  # each joint's last fresh angle
        self._k_last = [-1] * m  # ... and its cycle; -1: never reported
        self._gap = [1] * m
        self._check = [False] * m
        self._p_prev: Vector | None = None
        self._k_prev = -1
        self._p_d_prev = trajectory.position(t0 - period_s)
        self._k_prev_d = -1
        self._zero_tau = (0.0,) * m

    def update(self, k: int, feedback: Feedback, enabled: bool, t_ns: int) -> Trip | None:
        """Cycle ``k``: fill :attr:`record` (all but the timing and the command fields).

        ``record.tau`` is the torque to command; ``record.flags`` holds FEEDBACK_MISSING,
        SATURATED and DRIVES_NOT_ENABLED; ``law.reset_now`` tells whether the law restarted.

        :param k: cycle index (skipped cycles leave gaps).
        :param feedback: this cycle's joint feedback.
        :param enabled: the drives take torque (health OK); else zero torque, the law idle.
        :param t_ns: time of the trips, ns.
        :return: a trip (encoder jump, non-finite input, singular pose, workspace), or None.
        """
        q = feedback.q
        trip = self._encoder(k, q, feedback.fresh, t_ns)
        if trip is not None:
            return trip
        rec = self.record
        flags = 0 if feedback.complete else _FEEDBACK_MISSING
        # Before every joint has reported once there is no measured pose to control.
        pose_known = min(self._k_last) >= 0
        p_prev = self._p_prev
        p: Vector
        if pose_known:
            try:
                p, J, conditioning = self._kin.forward_jacobian_and_singularity(q)
            except NonFiniteInputError as exc:
                return Trip("non_finite", t_ns, str(exc))
            except SingularPoseError as exc:
                return Trip("singular_pose", t_ns, str(exc))
            except KinematicsError as exc:
                return Trip("workspace", t_ns, str(exc))
            trip = self._wd.singularity(conditioning, t_ns)
            if trip is not None:
                return trip
            # v by the time difference of p (Sec. IV), over the real gap of skipped cycles.
            if p_prev is not None:
                v = difference(p, p_prev, (k - self._k_prev) * self._T)
            else:
                v = (0.0,) * len(p)
        else:
            p = p_prev if p_prev is not None else (0.0,) * len(self._p_d_prev)
            v = (0.0,) * len(p)
        t_exp = self._t0 + k * self._T
        p_d = self._traj.position(t_exp)
        v_d = difference(p_d, self._p_d_prev, (k - self._k_prev_d) * self._T)
        law = self.law
        if enabled and pose_known:
            try:
                out = law.step(p, v, p_d, v_d, J)
            except NonFiniteInputError as exc:
                return Trip("non_finite", t_ns, str(exc))
            rec.f_star, rec.f, rec.kappa = out.f_star, out.f, out.kappa
            rec.tau_star, rec.tau = out.tau_star, out.tau
            if out.kappa < 1.0:
                flags |= _SATURATED
        else:
            law.idle()
            rec.f_star = rec.f = (0.0,) * len(p)
            rec.tau_star = rec.tau = self._zero_tau
            rec.kappa = 1.0
            flags |= _DRIVES_NOT_ENABLED
        if not feedback.voltage:
            flags |= _DRIVES_NOT_ENABLED
        state = law.state
        rec.cycle = k
        rec.t = t_exp
        rec.q = q
        rec.p, rec.v, rec.p_d, rec.v_d = p, v, p_d, v_d
        rec.a, rec.da = state.a, state.da
        rec.statusword = feedback.statusword
        rec.position_raw = feedback.position_raw
        rec.torque_actual_raw = feedback.torque_actual_raw
        rec.flags = flags
        if pose_known:
            self._p_prev = p
            self._k_prev = k
        self._p_d_prev = p_d
        self._k_prev_d = k
        return None

    def _encoder(self, k: int, q: Vector, fresh: Sequence[bool], t_ns: int) -> Trip | None:
        """The encoder-jump check of the fresh angles, then their bookkeeping."""
        q_last, k_last, gap, check = self._q_last, self._k_last, self._gap, self._check
        m = len(q_last)
        for i in range(m):
            # A joint's step is checked against its previous fresh angle, if it had one.
            check[i] = fresh[i] and k_last[i] >= 0
            gap[i] = k - k_last[i]
        trip = self._wd.encoder(q, q_last, gap, check, self.joint_names, t_ns)
        if trip is not None:
            return trip
        for i in range(m):
            if fresh[i]:
                q_last[i] = q[i]
                k_last[i] = k
        return None
