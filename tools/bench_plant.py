"""Benchmark and accuracy check of the five-bar plant (virtual_bus.plant).

Runs the paper's figure-eight (Λ = 6 s, about psmc_hil.kinematics.PAPER_CENTER) on the plant
under a joint-space PD controller (torques clipped to ±30 N·m), advancing the plant 1 ms per
call as the simulated drives do at each SYNC, and prints:

- the median wall time per simulated ms (10 sub-steps of 100 µs) of the default plant;
- the same for the plant with friction off, and with M(q), J(q), J̇q̇ evaluated every
  sub-step (``config_update_substeps = 1``);
- baseline: a bare Python loop of 10 iterations of a trivial float update, measured in the
  same run, and each figure's ratio to it;
- the error of the default settings: the recorded torque sequence replayed open loop on the
  plant with ``config_update_substeps = 1`` and on a reference with 10 µs sub-steps; max joint
  angle difference, max tip difference, and the relative energy drift of a friction-free,
  torque-free coast.

Usage: ``python tools/bench_plant.py [--seconds S] [--repeats N]``
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from collections.abc import Sequence
from dataclasses import replace

from psmc_hil.kinematics import PAPER_CENTER, PAPER_FIVE_BAR, FiveBar
from virtual_bus.plant import FiveBarPlant, PlantParams

MS = 1_000_000  # ns
KP = 3000.0  # N·m/rad
KD = 60.0  # N·m·s/rad
TAU_MAX = 30.0  # N·m


def figure_eight_joints(seconds: float, lam: float = 6.0) -> list[tuple[float, float]]:
    """Joint angles of the figure-eight (A_x 0.25 m, A_y 0.15 m) at every ms."""
    kin = FiveBar(PAPER_FIVE_BAR)
    cx, cy = PAPER_CENTER
    out = []
    for k in range(round(seconds * 1000) + 1):
        t = k * 1e-3
        p = (
            cx + 0.25 * math.sin(2 * math.pi * t / lam),
            cy + 0.15 * math.sin(4 * math.pi * t / lam),
        )
        out.append(kin.inverse(p))
    return out


def run_closed_loop(
    params: PlantParams, targets: list[tuple[float, float]]
) -> tuple[list[int], list[tuple[float, float]]]:
    """PD on the plant; returns the wall ns per advance_to(1 ms) and the torques applied."""
    plant = FiveBarPlant(params, targets[0])
    times = []
    torques = []
    clock = time.perf_counter_ns
    for k, (qd0, qd1) in enumerate(targets[1:], start=1):
        tau = []
        for i, qd in enumerate((qd0, qd1)):
            raw = KP * (qd - plant.joint_position(i)) - KD * plant.joint_velocity(i)
            tau.append(max(-TAU_MAX, min(TAU_MAX, raw)))
        plant.set_joint_torque(0, tau[0])
        plant.set_joint_torque(1, tau[1])
        torques.append((tau[0], tau[1]))
        start = clock()
        plant.advance_to(k * MS)
        times.append(clock() - start)
    return times, torques


def run_open_loop(
    params: PlantParams, q0: tuple[float, float], torques: list[tuple[float, float]]
) -> list[tuple[float, float, float, float]]:
    """Replay a torque sequence; (q0, q1, x, y) at every ms."""
    plant = FiveBarPlant(params, q0)
    out = []
    for k, (tau0, tau1) in enumerate(torques, start=1):
        plant.set_joint_torque(0, tau0)
        plant.set_joint_torque(1, tau1)
        plant.advance_to(k * MS)
        x, y = plant.tip_position()
        out.append((plant.joint_position(0), plant.joint_position(1), x, y))
    return out


def bare_loop() -> int:
    """Wall ns of one bare Python loop of 10 trivial float updates (the baseline)."""
    clock = time.perf_counter_ns
    start = clock()
    x = 0.0
    for _ in range(10):
        x = x * 0.5 + 1.0
    return clock() - start


def energy_drift(params: PlantParams, q0: tuple[float, float]) -> float:
    """Max relative change of the kinetic energy in a 2 s friction- and torque-free coast."""
    free = replace(
        params, coulomb_friction=0.0, stiction=0.0, viscous_friction=0.0, torque_time_constant=0.0
    )
    plant = FiveBarPlant(free, q0)
    plant.set_joint_torque(0, 6.0)
    plant.set_joint_torque(1, -4.0)
    plant.advance_to(50 * MS)
    plant.set_joint_torque(0, 0.0)
    plant.set_joint_torque(1, 0.0)
    e0 = plant.energy()
    worst = 0.0
    for k in range(1, 2001):
        plant.advance_to((50 + k) * MS)
        worst = max(worst, abs(plant.energy() - e0) / e0)
    return worst


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=6.0, help="simulated s per run")
    parser.add_argument("--repeats", type=int, default=3, help="runs per variant")
    args = parser.parse_args()

    targets = figure_eight_joints(args.seconds)
    default = PlantParams()
    variants = {
        "default (friction, config every 10 sub-steps)": default,
        "friction off": replace(default, coulomb_friction=0.0, stiction=0.0, viscous_friction=0.0),
        "config every sub-step": replace(default, config_update_substeps=1),
    }
    samples: dict[str, list[int]] = {name: [] for name in variants}
    baseline: list[int] = []
    torques: list[tuple[float, float]] = []
    for _ in range(args.repeats):
        # Interleaved, so that load changes on the shared machine hit every variant alike.
        for name, params in variants.items():
            times, run_torques = run_closed_loop(params, targets)
            samples[name].extend(times)
            if params is default:
                torques = run_torques
            baseline.extend(bare_loop() for _ in range(len(targets)))
    base_us = statistics.median(baseline) / 1000.0
    medians = {name: statistics.median(times) / 1000.0 for name, times in samples.items()}

    print(f"five-bar plant, {args.seconds:g} s figure-eight under joint PD, 1 ms per advance_to")
    print(f"baseline: bare Python loop of 10 float updates: {base_us:.3f} µs median")
    for name in variants:
        us = medians[name]
        print(f"  {name:48s} {us:7.2f} µs per simulated ms  ({us / base_us:6.1f}× baseline)")

    q0 = targets[0]
    coarse = run_open_loop(default, q0, torques)
    every = run_open_loop(replace(default, config_update_substeps=1), q0, torques)
    fine = run_open_loop(replace(default, substep=1e-5, config_update_substeps=1), q0, torques)

    def worst(
        a: Sequence[tuple[float, ...]], b: Sequence[tuple[float, ...]]
    ) -> tuple[float, float]:
        dq = max(max(abs(x[0] - y[0]), abs(x[1] - y[1])) for x, y in zip(a, b, strict=True))
        dp = max(math.hypot(x[2] - y[2], x[3] - y[3]) for x, y in zip(a, b, strict=True))
        return dq, dp

    dq, dp = worst(coarse, every)
    print(
        f"open-loop replay, default vs config every sub-step: max |Δq| {dq:.2e} rad, "
        f"max |Δp| {dp:.2e} m"
    )
    dq, dp = worst(coarse, fine)
    print(
        f"open-loop replay, default vs 10 µs sub-steps:       max |Δq| {dq:.2e} rad, "
        f"max |Δp| {dp:.2e} m"
    )
    print(
        f"energy drift, 2 s free coast (default sub-step):    {energy_drift(default, q0):.2e} "
        "relative"
    )


if __name__ == "__main__":
    main()
