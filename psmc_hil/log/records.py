"""The one cycle-state record the loop fills each cycle (``psmc_hil/msg/CycleState``).

The loop owns a single :class:`CycleRecord` for the whole run and overwrites its
fields every cycle, either in place (``rec.q[0] = ...``) or by assigning a new
sequence of the same length (``rec.q = q``); the logger encodes it at once into
bytes (``psmc_hil.log.cdr``), so nothing per cycle is kept. The fields are those of
``psmc_hil.log.schemas.CYCLE_STATE_FIELDS``, with their units.
"""

from __future__ import annotations

from collections.abc import Sequence

from psmc_hil.errors import ParameterError


class CycleRecord:
    """Preallocated state of one cycle: n Cartesian dimensions, m joints.

    :param n: Cartesian dimensions (2 for the planar manipulator), ≥ 1.
    :param m: joints, ≥ 1.
    :raises ParameterError: n or m below 1.
    """

    __slots__ = (
        "a",
        "compute_ns",
        "cycle",
        "da",
        "f",
        "f_star",
        "feedback_ns",
        "flags",
        "kappa",
        "lateness_ns",
        "m",
        "n",
        "p",
        "p_d",
        "position_raw",
        "q",
        "statusword",
        "t",
        "tau",
        "tau_star",
        "torque_actual_raw",
        "torque_cmd_raw",
        "v",
        "v_d",
    )

    def __init__(self, n: int, m: int) -> None:
        if n < 1 or m < 1:
            raise ParameterError(f"CycleRecord needs n >= 1 and m >= 1, got n={n}, m={m}")
        self.n = n
        self.m = m
        #: cycle index k.
        self.cycle = 0
        #: experiment time, s.
        self.t = 0.0
        #: joint angles, rad (m).
        self.q: Sequence[float] = [0.0] * m
        #: end-effector position, m (n).
        self.p: Sequence[float] = [0.0] * n
        #: end-effector velocity, m/s (n).
        self.v: Sequence[float] = [0.0] * n
        #: desired position, m (n).
        self.p_d: Sequence[float] = [0.0] * n
        #: desired velocity, m/s (n).
        self.v_d: Sequence[float] = [0.0] * n
        #: unconstrained force f* (eq. 29b), N (n).
        self.f_star: Sequence[float] = [0.0] * n
        #: commanded force κ f*, N (n).
        self.f: Sequence[float] = [0.0] * n
        #: Jᵀ f*, N·m (m).
        self.tau_star: Sequence[float] = [0.0] * m
        #: commanded joint torques Jᵀ f, N·m (m).
        self.tau: Sequence[float] = [0.0] * m
        #: κ of eq. 31 (1 when the allowable set is inactive).
        self.kappa = 1.0
        #: PSMC state a(k), m·s (n) (eq. 16).
        self.a: Sequence[float] = [0.0] * n
        #: PSMC state ∇a(k), m·s (n).
        self.da: Sequence[float] = [0.0] * n
        #: statusword 0x6041 per joint (m).
        self.statusword: Sequence[int] = [0] * m
        #: position actual 0x6064 per joint, increments (m).
        self.position_raw: Sequence[int] = [0] * m
        #: torque actual 0x6077 per joint, ‰ of rated torque (m).
        self.torque_actual_raw: Sequence[int] = [0] * m
        #: target torque 0x6071 sent per joint, ‰ of rated torque (m).
        self.torque_cmd_raw: Sequence[int] = [0] * m
        #: wake-up lateness, ns.
        self.lateness_ns = 0
        #: feedback complete → commands sent, ns.
        self.compute_ns = 0
        #: deadline → last feedback frame, ns.
        self.feedback_ns = 0
        #: ``CycleFlag`` bits.
        self.flags = 0

    def shape_errors(self) -> list[str]:
        """Fields whose length is not n or m as the schema requires (empty when all fit)."""
        n, m = self.n, self.m
        bad: list[str] = []
        for name in ("p", "v", "p_d", "v_d", "f_star", "f", "a", "da"):
            if len(getattr(self, name)) != n:
                bad.append(f"{name} has {len(getattr(self, name))} entries, n = {n}")
        for name in (
            "q",
            "tau_star",
            "tau",
            "statusword",
            "position_raw",
            "torque_actual_raw",
            "torque_cmd_raw",
        ):
            if len(getattr(self, name)) != m:
                bad.append(f"{name} has {len(getattr(self, name))} entries, m = {m}")
        return bad
