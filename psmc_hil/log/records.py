"""The one cycle-state record the loop fills each cycle (``psmc_hil/msg/CycleState``).

The loop owns a single :class:`CycleRecord` for the whole run and overwrites its
fields every cycle, either in place (``rec.q[0] = ...``) or by assigning a new
sequence of the same length (``rec.q = q``); the logger encodes it at once into
bytes (``psmc_hil.log.cdr``), so nothing per cycle is kept. The fields, their order,
sizes and units are ``psmc_hil.log.schemas.CYCLE_STATE_FIELDS``.
"""

from __future__ import annotations

from collections.abc import Sequence

from psmc_hil.errors import ParameterError
from psmc_hil.log.schemas import CYCLE_STATE_FIELDS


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
        # Each field's meaning and unit: CYCLE_STATE_FIELDS. The slots above are its names
        # (mypyc needs them spelled out; tests/test_cycle_state_fields.py ties the two).
        self.n = n
        self.m = m
        self.cycle = 0
        self.t = 0.0
        self.q: Sequence[float] = [0.0] * m
        self.p: Sequence[float] = [0.0] * n
        self.v: Sequence[float] = [0.0] * n
        self.p_d: Sequence[float] = [0.0] * n
        self.v_d: Sequence[float] = [0.0] * n
        self.f_star: Sequence[float] = [0.0] * n
        self.f: Sequence[float] = [0.0] * n
        self.tau_star: Sequence[float] = [0.0] * m
        self.tau: Sequence[float] = [0.0] * m
        self.kappa = 1.0
        self.a: Sequence[float] = [0.0] * n
        self.da: Sequence[float] = [0.0] * n
        self.statusword: Sequence[int] = [0] * m
        self.position_raw: Sequence[int] = [0] * m
        self.torque_actual_raw: Sequence[int] = [0] * m
        self.torque_cmd_raw: Sequence[int] = [0] * m
        self.lateness_ns = 0
        self.compute_ns = 0
        self.feedback_ns = 0
        self.flags = 0

    def shape_errors(self) -> list[str]:
        """Fields whose length is not n or m as the schema requires (empty when all fit)."""
        bad: list[str] = []
        for name, _typ, kind, _unit in CYCLE_STATE_FIELDS:
            if kind == "1":
                continue
            want = self.n if kind == "n" else self.m
            have = len(getattr(self, name))
            if have != want:
                bad.append(f"{name} has {have} entries, {kind} = {want}")
        return bad
