"""Benchmark: µs per 2-DOF PSMC step with the joint-torque limit (eq. 29 with eq. 30).

Inputs are realistic and precomputed: the paper's figure-eight (Λ = 6 s) about
``PAPER_CENTER`` on the ``PAPER_FIVE_BAR`` five-bar, with p a small tracking error off
p_d, v the backward difference of p, and J the five-bar's Jacobian at the pose. The law
(setting C of Table I, J-torque box of 30 N·m per joint) carries its state from step to
step as the loop does. Figures, measured in the same run (median of per-step times over
repeated batches, ``time.perf_counter_ns``):

- ``psmc``: one :meth:`psmc_hil.control.Psmc.step` per cycle (tracking: unsaturated);
- ``psmc saturated``: the same with a large error, so that κ < 1 every step (recovery);
- ``2x simple_pid`` (baseline): two ``simple_pid.PID`` calls per cycle (one per axis)
  on the same errors;

and each PSMC figure's ratio to the baseline.

Run: ``/tmp/venv/bin/python tools/bench_control.py [--batches 401] [--cycles 200]``. Batches
are kept short so that most of them run without being preempted on a shared machine.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

from simple_pid import PID

from psmc_hil.control import JointTorqueBox, Psmc, PsmcParams
from psmc_hil.kinematics import PAPER_CENTER, PAPER_FIVE_BAR, FiveBar
from psmc_hil.trajectory import FigureEight

T = 0.001  # s
SETTING_C = PsmcParams(K=80000.0, B=300.0, L=0.0, H=0.2, T=T)
TORQUE_LIMITS = (30.0, 30.0)  # N·m

Vec2 = tuple[float, float]
Inputs = tuple[Vec2, Vec2, Vec2, Vec2, tuple[Vec2, Vec2]]


def make_inputs(cycles: int, error: float) -> list[Inputs]:
    """(p, v, p_d, v_d, J) for *cycles* steps along the figure-eight, p off p_d by *error* m."""
    robot = FiveBar(PAPER_FIVE_BAR)
    figure = FigureEight(center=PAPER_CENTER)
    inputs: list[Inputs] = []
    p_previous: Vec2 | None = None
    for k in range(cycles):
        t = k * T
        (pdx, pdy), (vdx, vdy) = figure.sample(t, T)
        p = (pdx + error * (1.0 + 0.1 * (k % 7)), pdy - 0.5 * error)
        q = robot.inverse(p)
        p_measured, J = robot.forward_and_jacobian(q)
        v = (
            (0.0, 0.0)
            if p_previous is None
            else (
                (p_measured[0] - p_previous[0]) / T,
                (p_measured[1] - p_previous[1]) / T,
            )
        )
        p_previous = p_measured
        inputs.append((p_measured, v, (pdx, pdy), (vdx, vdy), J))
    return inputs


def psmc_batch(inputs: list[Inputs]) -> Callable[[], None]:
    law = Psmc(SETTING_C, JointTorqueBox(TORQUE_LIMITS), 2)

    def run() -> None:
        state = law.reset()
        step = law.step
        for p, v, p_d, v_d, J in inputs:
            state = step(state, p, v, p_d, v_d, J).state

    return run


def pid_batch(inputs: list[Inputs]) -> Callable[[], None]:
    """Two simple_pid.PID calls per cycle (x and y), on the same measurements."""
    pid_x = PID(80000.0, 0.0, 300.0, setpoint=0.0, sample_time=None)
    pid_y = PID(80000.0, 0.0, 300.0, setpoint=0.0, sample_time=None)

    def run() -> None:
        for p, _v, p_d, _v_d, _J in inputs:
            pid_x.setpoint = p_d[0]
            pid_y.setpoint = p_d[1]
            pid_x(p[0], dt=T)
            pid_y(p[1], dt=T)

    return run


def us_per_step(run: Callable[[], None], cycles: int) -> float:
    start = time.perf_counter_ns()
    run()
    return (time.perf_counter_ns() - start) / cycles / 1000.0


def saturated_fraction(inputs: list[Inputs]) -> float:
    """Share of the steps in which the torque limit binds (κ < 1)."""
    law = Psmc(SETTING_C, JointTorqueBox(TORQUE_LIMITS), 2)
    state, saturated = law.reset(), 0
    for p, v, p_d, v_d, J in inputs:
        out = law.step(state, p, v, p_d, v_d, J)
        state, saturated = out.state, saturated + (out.kappa < 1.0)
    return saturated / len(inputs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, default=401, help="timed batches (median taken)")
    parser.add_argument("--cycles", type=int, default=200, help="steps per batch")
    args = parser.parse_args()

    tracking = make_inputs(args.cycles, error=1e-4)
    recovery = make_inputs(args.cycles, error=0.05)
    runs = {
        "psmc": psmc_batch(tracking),
        "psmc saturated": psmc_batch(recovery),
        "2x simple_pid": pid_batch(tracking),
    }
    for run in runs.values():
        run()  # warm up
    # Interleave the batches so that machine noise hits all figures alike.
    samples: dict[str, list[float]] = {name: [] for name in runs}
    for _ in range(args.batches):
        for name, run in runs.items():
            samples[name].append(us_per_step(run, args.cycles))
    medians = {name: statistics.median(values) for name, values in samples.items()}
    baseline = medians["2x simple_pid"]
    print(
        f"steps per batch: {args.cycles}, batches: {args.batches}; "
        f"kappa < 1 in {saturated_fraction(tracking):.0%} (tracking) and "
        f"{saturated_fraction(recovery):.0%} (saturated) of the steps"
    )
    for name, value in medians.items():
        ratio = (
            "" if name == "2x simple_pid" else f"  ratio to 2x simple_pid: {value / baseline:.2f}"
        )
        print(f"{name:>15}: {value:6.2f} µs median per step{ratio}")


if __name__ == "__main__":
    main()
