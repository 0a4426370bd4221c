"""Watchdogs of the cyclic loop: each check returns ``None`` or a :class:`Trip` (no raising).

A trip ends the run in the safe stop (DESIGN.md "Reliability"): zero torque, drives disabled,
an event naming the watchdog and the time, the MCAP closed readable, exit code 3.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

#: The trip of a loop whose own commands missed the SYNC too many cycles in a row.
OVERRUN_STREAK: Final = "overrun_streak"


@dataclass(frozen=True, slots=True)
class Trip:
    """Why the loop stopped: the watchdog's stable name, when (ns of the loop clock), and detail."""

    name: str
    t_ns: int
    detail: str

    def line(self, t_start_ns: int, t0: float) -> str:
        """The one line a user reads: ``safe stop: watchdog feedback_missing at t=3.412 s: …``.

        :param t_start_ns: loop-clock time of the first cycle, ns.
        :param t0: experiment time of the first cycle, s: ``t=`` is experiment time, as in
            the log, the events and ``replay``.
        """
        t = t0 + (self.t_ns - t_start_ns) / 1e9
        return f"safe stop: watchdog {self.name} at t={t:.3f} s: {self.detail}"


@dataclass(frozen=True, slots=True)
class WatchdogLimits:
    """Thresholds; all per cycle of period T.

    :param feedback_missing_cycles: consecutive cycles without a joint's TPDO1 before a trip.
    :param max_joint_step: largest joint-angle change one period can bring, rad at the output axis
        (max motor speed / gear ratio · T, per joint).
    :param overrun_streak: consecutive cycles whose commands missed the next SYNC.
    :param singularity_min: smallest acceptable kinematic conditioning measure in [0, 1).
    """

    feedback_missing_cycles: int
    max_joint_step: tuple[float, ...]
    overrun_streak: int
    singularity_min: float


class Watchdogs:
    """Counting state of the loop's watchdogs. Every method is RT-safe."""

    __slots__ = ("_limits", "_missing", "_overruns")

    def __init__(self, limits: WatchdogLimits) -> None:
        self._limits = limits
        self._missing = [0] * len(limits.max_joint_step)
        self._overruns = 0

    def feedback(self, fresh: Sequence[bool], names: Sequence[str], t_ns: int) -> Trip | None:
        """Missing or stale feedback: a joint whose TPDO1 did not arrive for N cycles running."""
        limit = self._limits.feedback_missing_cycles
        for i, ok in enumerate(fresh):
            if ok:
                self._missing[i] = 0
                continue
            self._missing[i] += 1
            if self._missing[i] >= limit:
                return Trip(
                    "feedback_missing", t_ns, f"joint {names[i]}: no feedback for {limit} cycles"
                )
        return None

    def encoder(
        self,
        q: Sequence[float],
        q_last: Sequence[float],
        gap: Sequence[int],
        fresh: Sequence[bool],
        names: Sequence[str],
        t_ns: int,
    ) -> Trip | None:
        """An encoder jump no motor can make, or a non-finite angle, in a fresh sample.

        :param q: this cycle's angles, rad.
        :param q_last: each joint's previous fresh angle, rad.
        :param gap: cycles since that previous fresh angle (≥ 1).
        :param fresh: which joints reported this cycle (only those are checked).
        """
        for i, now in enumerate(q):
            if not fresh[i]:
                continue
            if not math.isfinite(now):
                return Trip("non_finite", t_ns, f"joint {names[i]}: angle is {now}")
            step = abs(now - q_last[i])
            limit = self._limits.max_joint_step[i] * gap[i]
            if step > limit:
                return Trip(
                    "encoder_jump",
                    t_ns,
                    f"joint {names[i]}: {step:.4g} rad in {gap[i]} period(s) "
                    f"(limit {limit:.4g} rad)",
                )
        return None

    def singularity(self, measure: float, t_ns: int) -> Trip | None:
        """A pose too near a singularity to trust the Jacobian."""
        if not measure >= self._limits.singularity_min:
            return Trip(
                "singular_pose",
                t_ns,
                f"conditioning {measure:.3g} below {self._limits.singularity_min:.3g}",
            )
        return None

    def overrun(self, missed: bool, t_ns: int) -> Trip | None:
        """A streak of cycles whose commands missed the next SYNC."""
        self._overruns = self._overruns + 1 if missed else 0
        if self._overruns >= self._limits.overrun_streak:
            return Trip(OVERRUN_STREAK, t_ns, f"{self._overruns} cycles in a row missed the SYNC")
        return None

    def reset_feedback(self) -> None:
        """Forget missing-feedback counts (after a drive was re-enabled)."""
        for i in range(len(self._missing)):
            self._missing[i] = 0
