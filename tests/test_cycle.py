"""The update step (psmc_hil.cycle): reset rule, poses, gaps, flags and trips as values."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest

from psmc_hil.control import JointTorqueBox, Psmc, PsmcParams, PsmcState
from psmc_hil.cycle import LawRun, PsmcCycle, difference
from psmc_hil.kinematics import PAPER_FIVE_BAR, FiveBar, FiveBarGeometry
from psmc_hil.log.records import CycleRecord
from psmc_hil.log.schemas import CycleFlag
from psmc_hil.watchdogs import WatchdogLimits, Watchdogs

T = 1e-3
KIN = FiveBar(PAPER_FIVE_BAR)
HOME = (0.0, 1.2)
Q_HOME = KIN.inverse(HOME)
#: distal links too short to join elbows far apart: q = (π, 0) cannot close
SHORT_DISTAL = FiveBarGeometry(0.3, (0.6, 0.6), (0.2, 0.2))


@dataclass
class Fb:
    """One cycle's feedback, the fields of ``drivers.cia402.drive.FeedbackSnapshot``."""

    q: tuple[float, ...] = Q_HOME
    fresh: tuple[bool, ...] = (True, True)
    complete: bool = True
    voltage: bool = True
    statusword: tuple[int, ...] = (0x0237, 0x0237)
    position_raw: tuple[int, ...] = (1, 2)
    torque_actual_raw: tuple[int, ...] = (3, 4)


class Hold:
    """p_d(t) = a fixed point (NaN when asked, for the non-finite trip)."""

    def __init__(self, point: tuple[float, float]) -> None:
        self.point = point

    def position(self, t: float) -> tuple[float, float]:
        return self.point


def law(limit: float = 30.0) -> Psmc:
    return Psmc(PsmcParams(K=800.0, B=4.0, L=0.05, H=0.04, T=T), JointTorqueBox([limit] * 2), 2)


def make(
    target: tuple[float, float] = (0.01, 1.2),
    limit: float = 30.0,
    step: float = 0.01,
    singularity_min: float = 0.0,
    kinematics: FiveBar = KIN,
) -> PsmcCycle:
    limits = WatchdogLimits(3, (step, step), 3, singularity_min)
    return PsmcCycle(
        law(limit), kinematics, Hold(target), Watchdogs(limits), ("left", "right"),
        CycleRecord(2, 2), 0.0, T,
    )


def test_the_law_resets_at_its_first_run_and_after_every_idle_cycle() -> None:
    cycle = make()
    assert cycle.update(0, Fb(), True, 0) is None
    assert cycle.law.reset_now
    first = cycle.record.a
    assert cycle.update(1, Fb(), True, 0) is None
    assert not cycle.law.reset_now
    held = cycle.record.a
    assert held != first
    assert cycle.update(2, Fb(), False, 0) is None  # drives not enabled: the law idles
    assert cycle.record.a == held
    assert cycle.record.tau == (0.0, 0.0)
    assert cycle.record.flags & CycleFlag.DRIVES_NOT_ENABLED
    assert cycle.update(3, Fb(), True, 0) is None
    assert cycle.law.reset_now  # from a = ∇a = 0 again
    assert cycle.record.a == first  # the same pose, error and p_d as cycle 0: the same step


def test_law_run_resumes_from_a_given_state_unless_it_restarts() -> None:
    run = LawRun(law())
    J = KIN.forward_and_jacobian(Q_HOME)[1]
    step = (HOME, (0.0, 0.0), (0.01, 1.2), (0.0, 0.0), J)
    first = run.step(*step)
    given = PsmcState(a=(1e-6, 0.0), da=(0.0, 0.0))
    run.resume(given)
    assert run.step(*step) == law().step(given, *step)
    run.idle()
    run.resume(given)
    assert run.step(*step) == first  # the restart wins over the resumed state
    assert run.reset_now


def test_no_pose_until_every_joint_has_reported() -> None:
    cycle = make()
    half = Fb(fresh=(True, False), complete=False)
    assert cycle.update(0, half, True, 0) is None
    rec = cycle.record
    assert rec.p == (0.0, 0.0) and rec.v == (0.0, 0.0)
    assert rec.tau == (0.0, 0.0)
    assert rec.flags == CycleFlag.DRIVES_NOT_ENABLED | CycleFlag.FEEDBACK_MISSING
    assert cycle.update(1, Fb(), True, 0) is None
    assert cycle.law.reset_now
    assert rec.p == pytest.approx(HOME, abs=1e-12)
    assert rec.v == (0.0, 0.0)  # no earlier pose to difference against
    assert rec.flags == 0
    assert rec.tau != (0.0, 0.0)


def test_skipped_cycles_widen_the_difference_and_the_encoder_limit() -> None:
    cycle = make(step=0.002)
    assert cycle.update(0, Fb(), True, 0) is None
    p0 = cycle.record.p
    moved = (Q_HOME[0] + 0.005, Q_HOME[1])  # 2.5 periods' worth of the step limit
    assert cycle.update(3, Fb(q=moved), True, 0) is None  # three periods later: allowed
    p3 = cycle.record.p
    assert cycle.record.v == difference(p3, p0, 3 * T)
    assert cycle.record.cycle == 3 and cycle.record.t == pytest.approx(3 * T)
    again = (moved[0] + 0.005, moved[1])
    trip = cycle.update(4, Fb(q=again), True, 7)
    assert trip is not None and trip.name == "encoder_jump" and trip.t_ns == 7
    assert "1 period(s)" in trip.detail


def test_a_stale_joint_is_not_checked_and_keeps_its_last_fresh_angle_s_cycle() -> None:
    cycle = make(step=0.002)
    assert cycle.update(0, Fb(), True, 0) is None
    stale = Fb(q=(Q_HOME[0] + 0.009, Q_HOME[1]), fresh=(False, True), complete=False)
    assert cycle.update(1, stale, True, 0) is None  # joint 0 not fresh: not checked
    assert cycle.record.flags & CycleFlag.FEEDBACK_MISSING
    # fresh again after 5 periods since its last fresh angle: limit 5 × 0.002
    assert cycle.update(5, Fb(q=(Q_HOME[0] + 0.009, Q_HOME[1])), True, 0) is None


def test_saturation_is_flagged_when_kappa_is_below_one() -> None:
    cycle = make(target=(0.05, 1.2), limit=0.5)
    assert cycle.update(0, Fb(), True, 0) is None
    rec = cycle.record
    assert rec.kappa < 1.0
    assert rec.flags == CycleFlag.SATURATED
    assert max(abs(t) for t in rec.tau) <= 0.5


def test_lost_voltage_flags_the_cycle_while_the_law_runs() -> None:
    cycle = make()
    assert cycle.update(0, Fb(voltage=False), True, 0) is None
    assert cycle.record.flags == CycleFlag.DRIVES_NOT_ENABLED
    assert cycle.record.tau != (0.0, 0.0)
    assert cycle.record.statusword == (0x0237, 0x0237)
    assert cycle.record.position_raw == (1, 2)
    assert cycle.record.torque_actual_raw == (3, 4)


@pytest.mark.parametrize(
    ("build", "feedback", "name"),
    [
        (lambda: make(), Fb(q=(math.nan, Q_HOME[1])), "non_finite"),
        (lambda: make(target=(math.nan, 1.2)), Fb(), "non_finite"),
        (lambda: make(kinematics=FiveBar(SHORT_DISTAL)), Fb(q=(math.pi, 0.0)), "workspace"),
        (lambda: make(kinematics=FiveBar(PAPER_FIVE_BAR, 0.999)), Fb(), "singular_pose"),
        (lambda: make(singularity_min=0.999), Fb(), "singular_pose"),
    ],
)
def test_trips_come_back_as_values(build: object, feedback: Fb, name: str) -> None:
    cycle = build()  # type: ignore[operator]
    trip = cycle.update(0, feedback, True, 42)
    assert trip is not None
    assert (trip.name, trip.t_ns) == (name, 42)
