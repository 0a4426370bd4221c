"""Tests of virtual_bus.plant: energy, stiction without chatter, torque lag, wall, force
windows, parameters, error paths, and the plant's independence from the rest of psmc_hil."""

from __future__ import annotations

import ast
import itertools
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from psmc_hil.kinematics import PAPER_CENTER, PAPER_FIVE_BAR, FiveBar, FiveBarGeometry
from virtual_bus.errors import SpecError
from virtual_bus.plant import (
    FiveBarPlant,
    ForceWindow,
    PlantError,
    PlantParams,
    Wall,
    _friction_solve,
    plant_event_from_mapping,
)

MS = 1_000_000
KIN = FiveBar(PAPER_FIVE_BAR)
Q_CENTER = KIN.inverse(PAPER_CENTER)
FREE = PlantParams(coulomb_friction=0.0, stiction=0.0, viscous_friction=0.0)
ROOT = Path(__file__).resolve().parent.parent


def coast(params: PlantParams) -> FiveBarPlant:
    """A plant set moving by a 50 ms torque pulse, then left without torque."""
    plant = FiveBarPlant(params, Q_CENTER)
    plant.set_joint_torque(0, 6.0)
    plant.set_joint_torque(1, -4.0)
    plant.advance_to(50 * MS)
    plant.set_joint_torque(0, 0.0)
    plant.set_joint_torque(1, 0.0)
    return plant


# ---------------------------------------------------------------- energy and dynamics


def test_energy_is_conserved_without_friction_and_torque() -> None:
    """Tolerance: 1e-5 relative over 2 s at 100 µs sub-steps (measured: about 1.3e-6)."""
    plant = coast(replace(FREE, torque_time_constant=0.0))
    e0 = plant.energy()
    assert e0 > 0.01  # J: it really moves (joint speeds of a few tenths of rad/s)
    start = plant.tip_position()
    for k in range(1, 2001):
        plant.advance_to((50 + k) * MS)
        assert plant.energy() == pytest.approx(e0, rel=1e-5)
    assert math.dist(start, plant.tip_position()) > 0.1  # m: through a good part of the space


def test_energy_is_dissipated_by_friction() -> None:
    plant = coast(replace(PlantParams(), torque_time_constant=0.0))
    energies = []
    for k in range(1, 301):
        plant.advance_to((50 + k) * MS)
        energies.append(plant.energy())
    assert all(b <= a for a, b in itertools.pairwise(energies))
    assert energies[-1] == 0.0  # both joints came to rest exactly


def test_coarse_configuration_update_matches_per_substep_update() -> None:
    """M(q), J(q), J̇q̇ every 10 sub-steps vs every sub-step, same torques, open loop."""
    runs = []
    for n in (10, 1):
        plant = FiveBarPlant(replace(PlantParams(), config_update_substeps=n), Q_CENTER)
        for k in range(1, 1001):
            plant.set_joint_torque(0, 25.0 * math.sin(2 * math.pi * k / 500))
            plant.set_joint_torque(1, 25.0 * math.cos(2 * math.pi * k / 400))
            plant.advance_to(k * MS)
        runs.append((plant.joint_position(0), plant.joint_position(1)))
    assert runs[0] == pytest.approx(runs[1], abs=1e-5)
    assert math.dist(runs[1], Q_CENTER) > 0.05  # rad: it moved


def test_result_does_not_depend_on_how_time_is_chunked() -> None:
    one = coast(PlantParams())
    one.advance_to(400 * MS)
    many = coast(PlantParams())
    for k in range(51, 401):
        many.advance_to(k * MS)
    odd = coast(PlantParams())
    for t in range(50 * MS + 37_000, 400 * MS, 1_234_567):
        odd.advance_to(t)  # sub-steps cut short at every call
    odd.advance_to(400 * MS)
    for i in (0, 1):
        assert many.joint_position(i) == one.joint_position(i)  # same grid: identical
        assert odd.joint_position(i) == pytest.approx(one.joint_position(i), abs=1e-9)
        assert odd.joint_velocity(i) == pytest.approx(one.joint_velocity(i), abs=1e-6)


# ---------------------------------------------------------------- friction


@pytest.mark.parametrize(("tau0", "tau1"), [(9.5, 0.0), (0.0, -9.9), (9.0, -9.0), (-9.9, 9.9)])
def test_stuck_joints_stay_stuck_below_stiction(tau0: float, tau1: float) -> None:
    plant = FiveBarPlant(PlantParams(), Q_CENTER)
    plant.set_joint_torque(0, tau0)
    plant.set_joint_torque(1, tau1)
    for k in range(1, 501):
        plant.advance_to(k * MS)
        assert plant.joint_velocity(0) == 0.0
        assert plant.joint_velocity(1) == 0.0
        assert (plant.joint_position(0), plant.joint_position(1)) == Q_CENTER


def test_joint_breaks_away_above_stiction_and_the_other_stays_stuck() -> None:
    plant = FiveBarPlant(PlantParams(), Q_CENTER)
    plant.set_joint_torque(0, 10.5)
    plant.set_joint_torque(1, 5.0)
    plant.advance_to(50 * MS)
    assert plant.joint_velocity(0) > 0.0
    assert plant.joint_position(0) > Q_CENTER[0]
    assert plant.joint_velocity(1) == 0.0  # held by its stiction despite the coupling
    assert plant.joint_position(1) == Q_CENTER[1]


def test_stiction_is_above_coulomb_friction() -> None:
    """A joint that slides keeps sliding under a torque between Coulomb and stiction."""
    plant = FiveBarPlant(PlantParams(), Q_CENTER)
    plant.set_joint_torque(0, 12.0)
    plant.advance_to(30 * MS)
    plant.set_joint_torque(0, 9.0)  # above 8 N·m Coulomb, below 10 N·m stiction
    plant.advance_to(300 * MS)
    assert plant.joint_velocity(0) > 0.05


def test_sliding_joint_stops_without_chatter() -> None:
    plant = FiveBarPlant(PlantParams(), Q_CENTER)
    plant.set_joint_torque(0, 20.0)
    plant.advance_to(40 * MS)
    plant.set_joint_torque(0, 3.0)  # below Coulomb: decelerates, then sticks
    speeds = []
    positions = []
    for k in range(1, 3001):
        plant.advance_to(40 * MS + k * 100_000)
        speeds.append(plant.joint_velocity(0))
        positions.append(plant.joint_position(0))
    stop = speeds.index(0.0)
    assert 0 < stop < 2000
    assert all(v > 0.0 for v in speeds[:stop])
    assert all(v == 0.0 for v in speeds[stop:])  # no sign flip-flop, exactly at rest
    assert len(set(positions[stop:])) == 1


def test_one_joint_stuck_while_the_other_slides() -> None:
    plant = FiveBarPlant(PlantParams(), Q_CENTER)
    plant.set_joint_torque(0, -3.0)
    plant.set_joint_torque(1, 25.0)
    for k in range(1, 201):
        plant.advance_to(k * MS)
        assert plant.joint_velocity(0) == 0.0
        assert plant.joint_position(0) == Q_CENTER[0]
    assert plant.joint_velocity(1) > 1.0


@settings(max_examples=300, deadline=None)
@given(
    st.floats(0.3, 2.0),
    st.floats(0.3, 2.0),
    st.floats(-0.9, 0.9),
    st.floats(-5e-3, 5e-3),
    st.floats(-5e-3, 5e-3),
    st.floats(0.0, 2e-3),
    st.floats(0.0, 2e-3),
)
def test_friction_solve_satisfies_the_optimality_conditions(
    k00: float, k11: float, coupling: float, p0: float, p1: float, f0: float, f1: float
) -> None:
    """v minimises ½ vᵀKv − pᵀv + f0|v0| + f1|v1|: (Kv − p)_i = −f_i sgn v_i, or |·| ≤ f_i at 0."""
    k01 = coupling * math.sqrt(k00 * k11)  # K symmetric positive definite
    v = _friction_solve(p0, p1, f0, f1, k00, k11, k01, 1.0 / (k00 * k11 - k01 * k01))
    residual = (k00 * v[0] + k01 * v[1] - p0, k01 * v[0] + k11 * v[1] - p1)
    for vi, ri, fi in zip(v, residual, (f0, f1), strict=True):
        if vi == 0.0:
            assert abs(ri) <= fi + 1e-15
        else:
            assert ri == pytest.approx(-math.copysign(fi, vi), abs=1e-15)


# ---------------------------------------------------------------- actuator lag


def test_torque_lag_step_response() -> None:
    plant = FiveBarPlant(PlantParams(torque_time_constant=5e-4), Q_CENTER)
    plant.set_joint_torque(0, 10.0)
    plant.set_joint_torque(1, -4.0)
    assert plant.applied_torque(0) == 0.0
    plant.advance_to(500_000)  # one time constant
    assert plant.applied_torque(0) == pytest.approx(10.0 * (1 - math.exp(-1.0)), rel=1e-12)
    assert plant.applied_torque(0) / 10.0 == pytest.approx(0.632, abs=1e-3)
    assert plant.applied_torque(1) == pytest.approx(-4.0 * (1 - math.exp(-1.0)), rel=1e-12)
    plant.advance_to(550_000)  # off the sub-step grid: a shortened sub-step
    assert plant.applied_torque(0) == pytest.approx(10.0 * (1 - math.exp(-1.1)), rel=1e-12)
    plant.advance_to(2_500_000)
    assert plant.applied_torque(0) == pytest.approx(10.0 * (1 - math.exp(-5.0)), rel=1e-12)


def test_zero_time_constant_applies_torque_at_once() -> None:
    plant = FiveBarPlant(PlantParams(torque_time_constant=0.0), Q_CENTER)
    plant.set_joint_torque(0, 7.0)
    plant.advance_to(100_000)
    assert plant.applied_torque(0) == 7.0


# ---------------------------------------------------------------- environment


def wall_through_tip(depth: float, **kwargs: float) -> Wall:
    """A wall with normal −y whose surface lies ``depth`` m below the start tip (tip inside)."""
    x, y = KIN.forward(Q_CENTER)
    return Wall(point=(x, y - depth), normal=(0.0, -2.0), **kwargs)


def test_wall_penetration_gives_the_spring_force() -> None:
    wall = wall_through_tip(1e-3, stiffness=5e4, damping=100.0)
    assert wall.normal == (0.0, -1.0)  # normalised
    plant = FiveBarPlant(replace(PlantParams(), wall=wall), Q_CENTER)
    assert plant.contact_force() == pytest.approx((0.0, -50.0), abs=1e-9)  # k δ along n


def test_wall_pushes_the_tip_out_and_never_pulls() -> None:
    wall = wall_through_tip(2e-3, stiffness=5e4, damping=10.0)
    plant = FiveBarPlant(replace(FREE, wall=wall), Q_CENTER)
    for k in range(1, 201):
        plant.advance_to(k * MS)
        _fx, fy = plant.contact_force()
        assert fy <= 0.0  # along the normal only: a push, never a pull
    assert plant.contact_force() == (0.0, 0.0)
    assert plant.tip_position()[1] < wall.point[1]  # out in free space
    assert plant.energy() > 0.0


def test_wall_penetration_under_a_steady_push_is_force_over_stiffness() -> None:
    x, y = KIN.forward(Q_CENTER)
    wall = Wall(point=(x, y + 1e-4), normal=(0.0, -1.0), stiffness=5e4, damping=200.0)
    push = ForceWindow(start=0.0, end=10.0, force=(0.0, 20.0))
    params = replace(FREE, viscous_friction=5.0, wall=wall, external_force=push)
    plant = FiveBarPlant(params, Q_CENTER)
    plant.advance_to(1500 * MS)
    depth = plant.tip_position()[1] - wall.point[1]
    assert depth == pytest.approx(20.0 / 5e4, rel=0.02)
    assert plant.contact_force()[1] == pytest.approx(-20.0, rel=0.02)


def test_force_window_acts_only_inside_it() -> None:
    window = ForceWindow(start=0.1, end=0.11, force=(15.0, 0.0))
    plant = FiveBarPlant(replace(FREE, torque_time_constant=0.0), Q_CENTER, events=[window])
    plant.advance_to(100 * MS)
    assert (plant.joint_velocity(0), plant.joint_velocity(1)) == (0.0, 0.0)
    (j00, j01), (j10, j11) = KIN.jacobian(Q_CENTER)
    plant.advance_to(110 * MS)
    # Impulse through Jᵀ: M Δq̇ = Jᵀ f Δt (M nearly constant over 10 ms).
    (i0, i1), m = plant.joint_inertia, plant.tip_mass
    m00 = i0 + m * (j00 * j00 + j10 * j10)
    m01 = m * (j00 * j01 + j10 * j11)
    m11 = i1 + m * (j01 * j01 + j11 * j11)
    v0, v1 = plant.joint_velocity(0), plant.joint_velocity(1)
    assert m00 * v0 + m01 * v1 == pytest.approx(j00 * 15.0 * 0.01, rel=0.01)
    assert m01 * v0 + m11 * v1 == pytest.approx(j01 * 15.0 * 0.01, rel=0.01)
    e_end = plant.energy()
    plant.advance_to(300 * MS)
    assert plant.energy() == pytest.approx(e_end, rel=1e-5)  # no force after the window


def test_scenario_origin_shifts_event_windows() -> None:
    window = ForceWindow(start=0.1, end=0.2, force=(0.0, 30.0))
    plant = FiveBarPlant(FREE, Q_CENTER, events=[window])
    plant.advance_to(50 * MS)
    plant.start_scenario(500 * MS)  # scenario time 0 = plant time 0.5 s
    plant.advance_to(599 * MS)
    assert plant.joint_velocity(0) == 0.0
    plant.advance_to(620 * MS)
    assert plant.joint_velocity(0) != 0.0


def test_timed_wall_appears_and_vanishes() -> None:
    wall = replace(wall_through_tip(1e-3), start=0.01, end=0.02)
    plant = FiveBarPlant(PlantParams(), Q_CENTER, events=[wall])
    assert plant.contact_force() == (0.0, 0.0)
    plant.advance_to(10 * MS)
    assert plant.contact_force()[1] < 0.0
    plant.advance_to(20 * MS)
    assert plant.contact_force() == (0.0, 0.0)


# ---------------------------------------------------------------- model mismatch, isolation


def test_plant_geometry_may_differ_from_the_controllers() -> None:
    robot = FiveBarGeometry(0.31, (0.61, 0.60), (0.90, 0.91))
    plant = FiveBarPlant(PlantParams(geometry=robot), Q_CENTER)
    assert plant.tip_position() == pytest.approx(FiveBar(robot).forward(Q_CENTER), abs=1e-15)
    assert math.dist(plant.tip_position(), KIN.forward(Q_CENTER)) > 0.005  # m


def test_plant_imports_only_kinematics_and_errors_of_psmc_hil() -> None:
    for name in ("plant.py", "plant_params.py"):
        tree = ast.parse((ROOT / "virtual_bus" / name).read_text())
        imported = {
            node.module
            for node in ast.walk(tree)
            if isinstance(node, ast.ImportFrom) and node.module is not None
        } | {
            alias.name
            for node in ast.walk(tree)
            if isinstance(node, ast.Import)
            for alias in node.names
        }
        assert {m for m in imported if m.split(".")[0] == "psmc_hil"} <= {
            "psmc_hil.kinematics",
            "psmc_hil.errors",
        }
    code = (
        "import sys, virtual_bus.plant; "
        "print(' '.join(sorted(m for m in sys.modules if m.split('.')[0] == 'psmc_hil')))"
    )
    loaded = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT
    ).stdout.split()
    assert set(loaded) <= {
        "psmc_hil",
        "psmc_hil.errors",
        "psmc_hil.kinematics",
    }


# ---------------------------------------------------------------- parameters and errors


def test_from_mapping_defaults_and_overrides() -> None:
    assert PlantParams.from_mapping({}, "rig.plant") == PlantParams()
    params = PlantParams.from_mapping(
        {
            "geometry": {"base_separation": 0.16, "proximal": [0.36, 0.35], "distal": 0.56},
            "gear_ratio": 120,
            "proximal_mass": [0.9, 1.0],
            "stiction": 12.0,
            "wall": {"point": [0.0, 0.3], "normal": [0, 1], "stiffness": 1e5},
            "external_force": {"start": 1.0, "end": 1.5, "force": [5, -5]},
        },
        "rig.plant",
    )
    assert params.geometry == FiveBarGeometry(0.16, (0.36, 0.35), (0.56, 0.56))
    assert params.gear_ratio == 120.0
    assert params.proximal_mass == (0.9, 1.0)
    assert params.wall == Wall(point=(0.0, 0.3), normal=(0.0, 1.0), stiffness=1e5)
    assert params.external_force == ForceWindow(1.0, 1.5, (5.0, -5.0))
    assert PlantParams.from_mapping({"joint_limits": None}, "p").joint_limits is None
    limits = PlantParams.from_mapping({"joint_limits": [[1, 3], [-1, 2]]}, "p").joint_limits
    assert limits == ((1.0, 3.0), (-1.0, 2.0))


@pytest.mark.parametrize(
    ("mapping", "path"),
    [
        ({"gear_ratoi": 100}, "rig.plant.gear_ratoi"),
        ({"gear_ratio": -1}, "rig.plant.gear_ratio"),
        ({"gear_ratio": True}, "rig.plant.gear_ratio"),
        ({"rotor_inertia": "big"}, "rig.plant.rotor_inertia"),
        ({"proximal_mass": [1.0, -0.1]}, "rig.plant.proximal_mass[1]"),
        ({"distal_mass": [1.0, 2.0, 3.0]}, "rig.plant.distal_mass"),
        ({"stiction": 5.0}, "rig.plant.stiction"),  # below Coulomb 8 N·m
        ({"viscous_friction": math.nan}, "rig.plant.viscous_friction"),
        ({"substep": 1e-3}, "rig.plant.substep"),
        ({"config_update_substeps": 0}, "rig.plant.config_update_substeps"),
        ({"joint_limits": [[1.0, 0.5], [0.0, 1.0]]}, "rig.plant.joint_limits[0]"),
        ({"joint_limits": [[0.0, 1.0]]}, "rig.plant.joint_limits"),
        ({"joint_limits": [[0.0, 1.0], [0.0, "x"]]}, "rig.plant.joint_limits[1][1]"),
        ({"geometry": {"base_separation": 5.0}}, "rig.plant.geometry"),
        ({"geometry": {"elbow": 1}}, "rig.plant.geometry.elbow"),
        ({"geometry": [1, 2]}, "rig.plant.geometry"),
        ({"wall": {"point": [0, 0], "normal": [0, 0]}}, "rig.plant.wall.normal"),
        ({"wall": {"normal": [0, 1]}}, "rig.plant.wall.point"),
        ({"wall": {"point": [0, 0], "normal": [0, 1], "stiffness": 0}}, "rig.plant.wall.stiffness"),
        (
            {"external_force": {"start": 2.0, "end": 1.0, "force": [1, 0]}},
            "rig.plant.external_force.end",
        ),
        (
            {"external_force": {"start": 0.0, "end": 1.0, "force": [1, "x"]}},
            "rig.plant.external_force.force[1]",
        ),
    ],
)
def test_from_mapping_errors_name_the_path(mapping: dict[str, object], path: str) -> None:
    with pytest.raises(SpecError) as info:
        PlantParams.from_mapping(mapping, "rig.plant")
    assert info.value.path == path
    assert str(info.value).startswith(path + ": ")


def test_plant_events_from_mapping() -> None:
    wall = plant_event_from_mapping(
        {"kind": "wall", "point": [0.1, 0.5], "normal": [1, 0], "start": 1.0, "end": 2.0},
        "scenario.events[1]",
    )
    assert wall == Wall(point=(0.1, 0.5), normal=(1.0, 0.0), start=1.0, end=2.0)
    force = plant_event_from_mapping(
        {"kind": "force", "start": 1.0, "end": 2.0, "force": [0, 10]}, "scenario.events[2]"
    )
    assert force == ForceWindow(1.0, 2.0, (0.0, 10.0))
    for bad, path in [
        ({"kind": "quake"}, "scenario.events[0].kind"),
        ({"kind": "force", "start": 1.0, "force": [0, 1]}, "scenario.events[0].end"),
        (
            {"kind": "wall", "point": [0, 0], "normal": [0, 1], "colour": "red"},
            "scenario.events[0].colour",
        ),
        ("wall", "scenario.events[0]"),
    ]:
        with pytest.raises(SpecError) as info:
            plant_event_from_mapping(bad, "scenario.events[0]")
        assert info.value.path == path


def test_bad_start_pose_is_a_spec_error() -> None:
    for q0 in [(math.nan, 1.0), (math.pi, 0.0, 1.0)]:
        with pytest.raises(SpecError) as info:
            FiveBarPlant(PlantParams(), q0)  # type: ignore[arg-type]
        assert info.value.path == "q0"
    wide = PlantParams(geometry=FiveBarGeometry(0.5, (0.3, 0.3), (0.3, 0.3)), joint_limits=None)
    with pytest.raises(SpecError):
        FiveBarPlant(wide, (math.pi, 0.0))  # does not close
    with pytest.raises(SpecError, match="stops") as info:
        FiveBarPlant(PlantParams(), (Q_CENTER[0], 1.7))  # beyond the right joint's 90° stop
    assert info.value.path == "q0"


def test_call_errors() -> None:
    plant = FiveBarPlant(PlantParams(), Q_CENTER)
    plant.advance_to(2 * MS)
    with pytest.raises(PlantError, match="back in time"):
        plant.advance_to(1 * MS)
    for call in (plant.joint_position, plant.joint_velocity, plant.applied_torque):
        with pytest.raises(PlantError, match="no joint"):
            call(2)
    with pytest.raises(PlantError, match="no joint"):
        plant.set_joint_torque(-1, 1.0)
    with pytest.raises(PlantError, match="not finite"):
        plant.set_joint_torque(0, math.inf)
    assert plant.time_ns == 2 * MS


def test_hard_stops_keep_the_mechanism_in_its_working_mode() -> None:
    plant = FiveBarPlant(FREE, Q_CENTER)
    (lo0, hi0), (lo1, hi1) = PlantParams().joint_limits or ((0.0, 0.0), (0.0, 0.0))
    plant.set_joint_torque(0, 30.0)
    plant.set_joint_torque(1, 30.0)
    for k in range(1, 3001):
        plant.advance_to(k * MS)
        assert lo0 <= plant.joint_position(0) <= hi0
        assert lo1 <= plant.joint_position(1) <= hi1
    assert plant.joint_position(0) == hi0  # pushed onto its upper stop, resting there
    assert plant.joint_velocity(0) == 0.0
    plant.set_joint_torque(0, -30.0)
    plant.advance_to(3100 * MS)
    assert plant.joint_position(0) < hi0  # leaves the stop when pushed back


def test_leaving_the_working_mode_jams_the_plant() -> None:
    plant = FiveBarPlant(replace(FREE, joint_limits=None), Q_CENTER)
    plant.set_joint_torque(0, 30.0)
    plant.set_joint_torque(1, 30.0)
    with pytest.raises(PlantError, match="left its working mode") as info:
        for k in range(1, 5001):
            plant.advance_to(k * MS)
    state = (plant.time_ns, plant.joint_position(0), plant.joint_position(1))
    with pytest.raises(PlantError) as again:
        plant.advance_to(plant.time_ns + 5 * MS)
    assert again.value is info.value
    assert (plant.time_ns, plant.joint_position(0), plant.joint_position(1)) == state
