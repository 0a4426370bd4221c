"""The loop's watchdogs (psmc_hil.watchdogs), each check on its own."""

from __future__ import annotations

import math

from psmc_hil.watchdogs import Trip, WatchdogLimits, Watchdogs

NAMES = ("left", "right")


def dogs(
    missing: int = 3, step: float = 0.01, streak: int = 3, conditioning: float = 0.1
) -> Watchdogs:
    return Watchdogs(WatchdogLimits(missing, (step, 2 * step), streak, conditioning))


def test_feedback_missing_trips_after_n_cycles_running_and_fresh_feedback_restarts() -> None:
    wd = dogs(missing=3)
    assert wd.feedback((True, False), NAMES, 1) is None
    assert wd.feedback((True, False), NAMES, 2) is None
    assert wd.feedback((True, True), NAMES, 3) is None  # the run of misses ends
    assert wd.feedback((True, False), NAMES, 4) is None
    assert wd.feedback((True, False), NAMES, 5) is None
    assert wd.feedback((True, False), NAMES, 6) == Trip(
        "feedback_missing", 6, "joint right: no feedback for 3 cycles"
    )


def test_reset_feedback_forgets_the_missing_counts() -> None:
    wd = dogs(missing=2)
    assert wd.feedback((False, True), NAMES, 1) is None
    wd.reset_feedback()
    assert wd.feedback((False, True), NAMES, 2) is None
    trip = wd.feedback((False, True), NAMES, 3)
    assert trip is not None and trip.name == "feedback_missing"


def test_encoder_limit_scales_with_the_gap_and_only_fresh_joints_are_checked() -> None:
    wd = dogs(step=0.01)
    assert wd.encoder((0.025, 0.0), (0.0, 0.0), (3, 1), (True, True), NAMES, 0) is None
    trip = wd.encoder((0.025, 0.0), (0.0, 0.0), (2, 1), (True, True), NAMES, 9)
    assert trip is not None
    assert (trip.name, trip.t_ns) == ("encoder_jump", 9)
    assert trip.detail == "joint left: 0.025 rad in 2 period(s) (limit 0.02 rad)"
    # joint right's own limit is 0.02 rad per period; a stale joint is not checked
    assert wd.encoder((0.0, 0.03), (0.0, 0.0), (1, 1), (True, False), NAMES, 0) is None
    trip = wd.encoder((0.0, 0.03), (0.0, 0.0), (1, 1), (True, True), NAMES, 0)
    assert trip is not None and trip.detail.startswith("joint right: 0.03 rad")


def test_a_non_finite_fresh_angle_trips() -> None:
    trip = dogs().encoder((math.inf, 0.0), (0.0, 0.0), (1, 1), (True, True), NAMES, 4)
    assert trip == Trip("non_finite", 4, "joint left: angle is inf")


def test_conditioning_below_the_minimum_or_nan_trips() -> None:
    wd = dogs(conditioning=0.1)
    assert wd.singularity(0.1, 0) is None
    trip = wd.singularity(0.05, 3)
    assert trip == Trip("singular_pose", 3, "conditioning 0.05 below 0.1")
    trip = wd.singularity(math.nan, 3)
    assert trip is not None and trip.name == "singular_pose"


def test_overrun_streak_counts_consecutive_misses_only() -> None:
    wd = dogs(streak=3)
    assert wd.overrun(True, 1) is None
    assert wd.overrun(True, 2) is None
    assert wd.overrun(False, 3) is None
    assert wd.overrun(True, 4) is None
    assert wd.overrun(True, 5) is None
    assert wd.overrun(True, 6) == Trip("overrun_streak", 6, "3 cycles in a row missed the SYNC")


def test_trip_line_is_in_experiment_time() -> None:
    trip = Trip("bus_off", 2_500_000_000, "the CAN controller reports bus-off")
    line = trip.line(t_start_ns=1_000_000_000, t0=-0.5)
    assert line == "safe stop: watchdog bus_off at t=1.000 s: the CAN controller reports bus-off"
