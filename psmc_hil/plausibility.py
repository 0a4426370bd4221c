"""Physical plausibility of a validated configuration: what bring-up would refuse, and what
is possible but most likely a unit slip.

:func:`check_plausibility` runs after every key has been read. An *error* (raised as
:class:`~psmc_hil.errors.ConfigError`) is a value bring-up would refuse or that cannot
work: a ``torque_limit`` that max torque 0x6072 cannot be set to, given the motor rated
torque 0x6076 and the gear (read from the EDS the drives use). A *warning* (returned, one
located line each) is a value that is possible but implausible: a ``gear_ratio`` below 1 or
above 1000, a ``counts_per_rev`` that looks like a resolution in bits, and, on the virtual
rig where the plant is known, gains that make the discrete loop unstable at ``loop.period``
or a K too soft for the plant's friction (:mod:`psmc_hil.gain_check`). Every message names
the key path and the value with its unit.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import can

from psmc_hil.config_model import Config, JointConfig
from psmc_hil.config_schema import Document, child_path

if TYPE_CHECKING:  # canopen is imported only when an EDS is read
    from psmc_hil.eds_file import EdsFacts

UINT16_MAX = 0xFFFF
"""0x6072 is UNSIGNED16: the largest max torque any drive can hold, ‰."""
GEAR_PLAUSIBLE = (1.0, 1000.0)
"""Gear ratios of robot joints: direct drive (1) to a two-stage reduction (1000:1)."""
BITS_LIKE = 64
"""A ``counts_per_rev`` at most this reads as a resolution in bits (no encoder is that coarse)."""


def check_plausibility(
    document: Document,
    config: Config,
    facts_of: Callable[[Path], EdsFacts | None],
    *,
    virtual: bool,
) -> tuple[str, ...]:
    """Check ``config`` against physics and the drives' EDS.

    :param facts_of: the :class:`EdsFacts` of an EDS file, or ``None`` when not read.
    :param virtual: the run is on the virtual rig (the simulated drives' EDS and rated
        torque apply), else on the configured bus (``drives.eds``).
    :returns: the warnings, each a one-line located message.
    :raises ConfigError: the first error.
    """
    warnings: list[str] = []
    for index, joint in enumerate(config.joints):
        path = child_path("joints", index)
        found = _joint_warnings(document, path, joint)
        warnings.extend(found)
        rated, high, drive = _torque_objects(config, index, facts_of, virtual)
        _check_torque_limit(document, path, joint, rated, high, drive, suspect=bool(found))
    if virtual and config.rig is not None:
        warnings.extend(_gain_warnings(document, config))
    return tuple(warnings)


def _joint_warnings(document: Document, path: str, joint: JointConfig) -> list[str]:
    found = []
    low, high = GEAR_PLAUSIBLE
    if not low <= joint.gear_ratio <= high:
        why = (
            "a gear below 1 would make the joint turn faster than its motor"
            if joint.gear_ratio < low
            else "more than a two-stage reduction"
        )
        found.append(
            str(
                document.error(
                    child_path(path, "gear_ratio"),
                    f"{joint.gear_ratio:g} motor revolutions per output revolution is implausible "
                    f"({why}); a 100:1 gear is 100",
                )
            )
        )
    if joint.counts_per_rev <= BITS_LIKE:
        found.append(
            str(
                document.error(
                    child_path(path, "counts_per_rev"),
                    f"{joint.counts_per_rev} increments per motor revolution looks like a "
                    f"resolution in bits: {joint.counts_per_rev} bits is "
                    f"{2**joint.counts_per_rev} increments",
                )
            )
        )
    return found


def _torque_objects(
    config: Config, index: int, facts_of: Callable[[Path], EdsFacts | None], virtual: bool
) -> tuple[int | None, int, str]:
    """(rated torque 0x6076 in mN·m or ``None`` if unknown, the most 0x6072 accepts in ‰,
    where those come from) for joint ``index``."""
    if virtual and config.rig is not None:
        drive = config.rig.drives[index]
        facts = facts_of(drive.eds)
        high = (
            UINT16_MAX if facts is None or facts.max_torque_high is None else facts.max_torque_high
        )
        rated = round(drive.rated_torque * 1000.0)
        return rated, high, f"drive node {drive.node_id} (simulated, EDS {drive.eds.name})"
    node = config.joints[index].node_id
    if config.drives.eds is None:
        return None, UINT16_MAX, f"drive node {node}"
    facts = facts_of(config.drives.eds)
    if facts is None:
        return None, UINT16_MAX, f"drive node {node}"
    high = UINT16_MAX if facts.max_torque_high is None else facts.max_torque_high
    return facts.rated_torque_mNm, high, f"drive node {node} (EDS {config.drives.eds.name})"


def _check_torque_limit(
    document: Document,
    path: str,
    joint: JointConfig,
    rated_mNm: int | None,
    high: int,
    drive: str,
    *,
    suspect: bool,
) -> None:
    """0x6072 = floor(torque_limit / (rated · gear · efficiency) · 1000) must be in 1…high ‰
    (``drivers.cia402.units.JointUnits.max_torque_permille``, eq. 30's limit at the drive)."""
    if rated_mNm is None or rated_mNm <= 0:
        return
    from drivers.cia402.units import JointUnits

    units = JointUnits(
        joint.counts_per_rev,
        joint.gear_ratio,
        joint.sign,
        joint.offset,
        rated_mNm,
        joint.efficiency,
    )
    per_permille = abs(units.torque(1))  # N·m at the output axis per ‰
    full = (
        f"the rated {rated_mNm / 1000:g} N·m × gear_ratio {joint.gear_ratio:g} × efficiency "
        f"{joint.efficiency:g}"
    )
    key = child_path(path, "torque_limit")
    most = high * per_permille
    if joint.torque_limit > most * (1.0 + 1e-9):
        milli = most * 10.0 < joint.torque_limit <= most * 1000.0
        hint = " (is it in mN·m?)" if milli else ""
        if suspect:
            hint += f"; check {path}.gear_ratio and counts_per_rev too"
        raise document.error(
            key,
            f"{joint.torque_limit:g} N·m is above what {drive} accepts: max torque 0x6072 is "
            f"at most {high} ‰ of {full}, {most:.4g} N·m at the output{hint}",
        )
    if math.floor(joint.torque_limit / per_permille + 1e-9) < 1:
        raise document.error(
            key,
            f"{joint.torque_limit:g} N·m is below one step of max torque 0x6072 of {drive} "
            f"(1 ‰ of {full} = {per_permille:.4g} N·m): the drive would give no torque",
        )


FRICTION_ERROR_LIMIT = 0.005
"""Largest error, m, the position gain may need to balance the plant's friction unwarned."""
GROWTH_LIMIT = 10.0
"""A 1 mm error growing more than this many times in 1 s: the linear loop is unstable."""


def _gain_warnings(document: Document, config: Config) -> list[str]:
    """The gains against the simulated plant at the run's start point and ``loop.period``:
    an unstable linear loop (:func:`psmc_hil.gain_check.linear_growth`), or a K too soft
    for the plant's friction. Only on the virtual rig: on hardware the plant is unknown."""
    from psmc_hil.control import PsmcParams
    from psmc_hil.errors import HilError
    from psmc_hil.gain_check import (
        cartesian_masses,
        friction_error,
        largest_singular_value,
        linear_growth,
    )
    from psmc_hil.kinematics import FiveBar
    from psmc_hil.rig_seam import virtual_rig

    rig = config.rig
    if rig is None:
        return []
    plant = rig.plant
    try:
        kinematics = FiveBar(plant.geometry)
        start = rig.start or config.trajectory.build().position(config.scenario.t0)
        q = kinematics.inverse(start)
        _, J = kinematics.forward_and_jacobian(q)
        joint_inertia, tip_mass = virtual_rig().joint_masses(rig, q)
        light, _ = cartesian_masses(J, joint_inertia, tip_mass)
        reach = largest_singular_value(J)
    except (HilError, can.CanError, ValueError, ArithmeticError):
        return []  # a start pose the plant cannot take is the rig's own error
    if not (light > 0.0 and reach > 0.0):
        return []
    c = config.controller
    T = config.loop.period
    gains = {"K": c.K, "B": c.B, "L": c.L, "H": c.H}
    found = []
    growth = linear_growth(PsmcParams(**gains, T=T), light)
    if growth > GROWTH_LIMIT:
        key = _unstable_gain(gains, T, light)
        found.append(
            str(
                document.error(
                    f"controller.{key}" if key else "controller",
                    f"K = {c.K:g} N/m, B = {c.B:g} N·s/m, L = {c.L:g} N/(m·s), H = {c.H:g} s "
                    f"make the loop unstable at loop.period = {T * 1e3:g} ms on the simulated "
                    f"plant (a 1 mm error grows {growth:.2g}-fold in 1 s along its lightest "
                    f"axis, {light:.3g} kg, at the start point): the arm will chatter against "
                    "its force and torque limits",
                )
            )
        )
    friction = plant.coulomb_friction / reach
    error = friction_error(c.K, friction)
    if error > FRICTION_ERROR_LIMIT:
        slowly = "; the integral term L reduces it only over time" if c.L > 0 else ""
        found.append(
            str(
                document.error(
                    "controller.K",
                    f"{c.K:g} N/m balances the simulated plant's Coulomb friction "
                    f"({plant.coulomb_friction:g} N·m at the joints, at least {friction:.3g} N "
                    f"at the tool) only at an error of {error * 1e3:.3g} mm{slowly}",
                )
            )
        )
    return found


def _unstable_gain(gains: dict[str, float], T: float, mass: float) -> str | None:
    """The gain (B, then K) whose tenth or hundredth alone makes the loop stable, if any."""
    from psmc_hil.control import PsmcParams
    from psmc_hil.gain_check import linear_growth

    for key in ("B", "K"):
        for factor in (0.1, 0.01):
            trial = {**gains, key: gains[key] * factor}
            if linear_growth(PsmcParams(**trial, T=T), mass) <= GROWTH_LIMIT:
                return key
    return None


def eds_facts_reader(required: tuple[int, ...]) -> Callable[[Path], EdsFacts | None]:
    """A cached reader of EDS facts that answers ``None`` for a file it cannot read (the
    file's own check reports that)."""
    from psmc_hil.eds_file import EdsError, read_eds

    cache: dict[Path, EdsFacts | None] = {}

    def facts_of(path: Path) -> EdsFacts | None:
        if path not in cache:
            try:
                cache[path] = read_eds(path, required)
            except EdsError:
                cache[path] = None
        return cache[path]

    return facts_of


def print_warnings(config: Config) -> None:
    """Each warning of ``config`` as one line on stderr: ``psmc-hil: warning: FILE:LINE: ...``."""
    for warning in config.warnings:
        print(f"psmc-hil: warning: {warning}", file=sys.stderr)


def warnings_suffix(config: Config) -> str:
    """``"; 2 warnings (above)"`` for the check-config summary, ``""`` without warnings."""
    count = len(config.warnings)
    if not count:
        return ""
    return f"; {count} warning{'s' if count > 1 else ''} (above)"
