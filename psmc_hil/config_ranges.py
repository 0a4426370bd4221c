"""The physically meaningful range of every numeric configuration key.

The section readers check types and the relations between keys (``feedback_deadline <
period``); this table bounds each number to what a real rig can mean, so that a unit slip or
a hostile value (``1e308``, an integer of 400 digits, a babble ``rate`` of 10⁹ frames/s)
is a one-line error instead of an overflow, an endless loop or an exhausted memory.

:func:`check_ranges` walks the merged document before it is read: every number whose key
path is in :data:`RANGES` must lie within its range. Keys are written with list indices
dropped (``joints[].torque_limit``); a key that may be a number or a list of numbers
(``rig.plant.proximal_mass``) has one entry for both. ``bus.options`` (python-can's own
arguments) is not checked here. docs/configuration.md lists the ranges.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from psmc_hil.config_schema import Document, child_path, describe, finite_float


@dataclass(frozen=True)
class Range:
    """Range ``[low, high]`` (``(low, high]`` when ``open_low``) of one key, in ``unit``;
    ``why`` explains a bound."""

    low: float
    high: float
    unit: str = ""
    why: str = ""
    open_low: bool = False

    def holds(self, number: float) -> bool:
        """Whether ``number`` lies in the range."""
        above = number > self.low if self.open_low else number >= self.low
        return above and number <= self.high

    def text(self) -> str:
        """``(0, 10000] N·m`` as an error message shows it."""
        unit = f" {self.unit}" if self.unit else ""
        why = f" ({self.why})" if self.why else ""
        return f"{'(' if self.open_low else '['}{self.low:g}, {self.high:g}]{unit}{why}"


_DAY = 86_400.0
_TIME = Range(-1e6, 1e6, "s", "experiment time within ±11.5 days")
_RUN_TIME = Range(0.0, 1e6, "s", "a bus-time instant within 11.5 days")
_LENGTH = Range(1e-3, 10.0, "m", "a link of a manipulator")
_POINT = Range(-100.0, 100.0, "m", "a point within 100 m of the base")
_ANGLE = Range(-100.0, 100.0, "rad", "about 16 turns")
_GEAR = Range(1e-3, 1e4, "", "motor revolutions per output revolution")
_COUNTS = Range(
    1, 2**31, "increments", "the int32 encoder position must wrap at most once a revolution"
)
_NODE = Range(1, 127, "", "CANopen node ids")
_EFFICIENCY = Range(0.0, 1.0, open_low=True)
_WATCHDOG = Range(0.0, 60.0, "s")
_CAN_ID = Range(0, 0x1FFFFFFF, "", "29-bit CAN ids")
_FORCE = Range(-1e5, 1e5, "N")
_MASS = Range(0.0, 1e3, "kg")
_JOINT_INDEX = Range(0, 126, "", "a joint index")

RANGES: dict[str, Range] = {
    "bus.bitrate": Range(10_000, 1_000_000, "bit/s", "classic CAN"),
    "loop.period": Range(1e-6, 1.0, "s"),
    "loop.feedback_deadline": Range(0.0, 1.0, "s"),
    "loop.sleep_margin": Range(0.0, 1.0, "s"),
    "loop.priority": Range(1, 99, "", "SCHED_FIFO priorities"),
    "loop.cpu": Range(0, 4095, "", "a CPU number"),
    "robot.five_bar.base_separation": _LENGTH,
    "robot.five_bar.proximal": _LENGTH,
    "robot.five_bar.distal": _LENGTH,
    "robot.serial_2link.l1": _LENGTH,
    "robot.serial_2link.l2": _LENGTH,
    "joints[].node_id": _NODE,
    "joints[].counts_per_rev": _COUNTS,
    "joints[].gear_ratio": _GEAR,
    "joints[].sign": Range(-1, 1),
    "joints[].offset": _ANGLE,
    "joints[].torque_limit": Range(0.0, 1e5, "N·m", "at the output axis", open_low=True),
    "joints[].efficiency": _EFFICIENCY,
    "controller.K": Range(0.0, 1e8, "N/m", open_low=True),
    "controller.B": Range(0.0, 1e6, "N·s/m"),
    "controller.L": Range(0.0, 1e10, "N/(m·s)"),
    "controller.H": Range(0.0, 100.0, "s"),
    "controller.limits.force_norm": Range(0.0, 1e5, "N", open_low=True),
    "trajectory.Ax": Range(0.0, 100.0, "m"),
    "trajectory.Ay": Range(0.0, 100.0, "m"),
    "trajectory.Lambda": Range(1e-3, _DAY, "s"),
    "trajectory.center": _POINT,
    "trajectory.point": _POINT,
    "trajectory.before": _POINT,
    "trajectory.after": _POINT,
    "trajectory.t_step": _TIME,
    "scenario.duration": Range(0.0, 1e6, "s", "11.5 days", open_low=True),
    "scenario.t0": _TIME,
    "scenario.seed": Range(0, 2**64 - 1, "", "a 64-bit seed"),
    "scenario.events[].t": _TIME,
    "scenario.events[].offset": _POINT,
    "scenario.events[].start": _TIME,
    "scenario.events[].end": _TIME,
    "scenario.events[].increments": Range(-(2**31), 2**31 - 1, "increments", "int32"),
    "scenario.events[].joint": _JOINT_INDEX,
    "scenario.events[].point": _POINT,
    "scenario.events[].normal": Range(-1e3, 1e3),
    "scenario.events[].stiffness": Range(0.0, 1e9, "N/m"),
    "scenario.events[].damping": Range(0.0, 1e7, "N·s/m"),
    "scenario.events[].force": _FORCE,
    "drives.heartbeat_period": Range(0.0, 65.535, "s", "0x1017 is 16-bit ms", open_low=True),
    "drives.heartbeat_timeout": Range(0.0, 600.0, "s", open_low=True),
    "drives.sdo_timeout": Range(0.0, 60.0, "s", open_low=True),
    "drives.bootup_timeout": Range(0.0, 600.0, "s", open_low=True),
    "drives.step_timeout": Range(0.0, 600.0, "s", open_low=True),
    "drives.reset_retries": Range(0, 1000),
    "drives.bus_load_ceiling": Range(0.0, 1.0, open_low=True),
    "drives.host_node_id": Range(1, 127, "", "a CANopen node id"),
    "drives.host_heartbeat_period": Range(0.001, 65.535, "s", "0x1017 is 16-bit ms"),
    "drives.consumer_heartbeat_time": Range(0.0, 65.535, "s", "0x1016 is 16-bit ms", open_low=True),
    "drives.abort_connection_option": Range(-32768, 32767, "", "0x6007 is INTEGER16"),
    "drives.safe_stop_timeout": Range(0.0, 60.0, "s", open_low=True),
    "drives.safe_stop_sdo_timeout": Range(0.0, 10.0, "s", open_low=True),
    "watchdogs.feedback_missing_cycles": Range(1, 100_000, "cycles"),
    "watchdogs.max_motor_speed": Range(0.0, 1e4, "rad/s", "95000 rpm", open_low=True),
    "watchdogs.overrun_streak": Range(1, 100_000_000, "cycles"),
    "watchdogs.singularity_min": Range(0.0, 1.0),
    "log.queue_size": Range(1, 1 << 24, "entries", "the queue is held in memory"),
    "log.flush_interval": Range(0.0, 0.5, "s", open_low=True),
    "rig.drives[].node_id": _NODE,
    "rig.drives[].counts_per_rev": _COUNTS,
    "rig.drives[].gear_ratio": _GEAR,
    "rig.drives[].sign": Range(-1, 1),
    "rig.drives[].offset": _ANGLE,
    "rig.drives[].rated_torque": Range(0.0, 1e3, "N·m", "at the motor", open_low=True),
    "rig.drives[].efficiency": _EFFICIENCY,
    "rig.drives[].max_torque": Range(0, 0xFFFF, "‰", "0x6072 is UNSIGNED16"),
    "rig.drives[].sync_timeout": _WATCHDOG,
    "rig.drives[].command_timeout": _WATCHDOG,
    "rig.drives[].heartbeat_period": Range(0.0, 65.535, "s", "0x1017 is 16-bit ms"),
    "rig.plant.geometry.base_separation": _LENGTH,
    "rig.plant.geometry.proximal": _LENGTH,
    "rig.plant.geometry.distal": _LENGTH,
    "rig.plant.gear_ratio": _GEAR,
    "rig.plant.rotor_inertia": Range(0.0, 1.0, "kg·m²", "at the motor shaft"),
    "rig.plant.proximal_mass": _MASS,
    "rig.plant.distal_mass": _MASS,
    "rig.plant.tip_mass": _MASS,
    "rig.plant.coulomb_friction": Range(0.0, 1e4, "N·m"),
    "rig.plant.stiction": Range(0.0, 1e4, "N·m"),
    "rig.plant.viscous_friction": Range(0.0, 1e4, "N·m·s/rad"),
    "rig.plant.torque_time_constant": Range(0.0, 1.0, "s"),
    "rig.plant.substep": Range(1e-6, 1e-4, "s", "at most 1 million integration steps per s"),
    "rig.plant.config_update_substeps": Range(1, 100),
    "rig.plant.joint_limits": _ANGLE,
    "rig.plant.wall.point": _POINT,
    "rig.plant.wall.normal": Range(-1e3, 1e3),
    "rig.plant.wall.stiffness": Range(0.0, 1e9, "N/m"),
    "rig.plant.wall.damping": Range(0.0, 1e7, "N·s/m"),
    "rig.plant.wall.start": _TIME,
    "rig.plant.wall.end": _TIME,
    "rig.plant.external_force.start": _TIME,
    "rig.plant.external_force.end": _TIME,
    "rig.plant.external_force.force": _FORCE,
    "rig.start": _POINT,
    "rig.faults[].start": _TIME,
    "rig.faults[].end": _TIME,
    "rig.faults[].increments": Range(-(2**31), 2**31 - 1, "increments", "int32"),
    "rig.faults[].joint": _JOINT_INDEX,
    "rig.bus_faults[].id": _CAN_ID,
    "rig.bus_faults[].ids": _CAN_ID,
    "rig.bus_faults[].id_range": _CAN_ID,
    "rig.bus_faults[].start": _RUN_TIME,
    "rig.bus_faults[].end": _RUN_TIME,
    "rig.bus_faults[].probability": Range(0.0, 1.0),
    "rig.bus_faults[].delay": Range(0.0, 10.0, "s"),
    "rig.bus_faults[].rate": Range(
        0.0, 1e6 / 47, "frames/s", "a CAN frame takes at least 47 bit times at 1 Mbit/s"
    ),
    "rig.bus_faults[].data": Range(0, 255, "", "bytes"),
}
"""Key path (indices dropped) → its range. The readers add the open ends (``> 0``)."""

_INDEX = re.compile(r"\[\d+\]")


def range_key(path: str) -> str:
    """``joints[1].torque_limit`` → ``joints[].torque_limit``; a trailing index is dropped
    too (``rig.start[0]`` → ``rig.start``), so one entry covers a number and a list of them."""
    key = _INDEX.sub("[]", path)
    while key.endswith("[]"):
        key = key[:-2]
    return key


def numeric_leaves(value: Any, path: str = "") -> Iterator[tuple[str, int | float]]:
    """Every number (booleans are not) below ``value``, with its key path."""
    if isinstance(value, dict):
        for key, item in value.items():
            if path == "bus" and key == "options":
                continue
            yield from numeric_leaves(item, child_path(path, key))
    elif isinstance(value, list):
        for index, item in enumerate(value):
            yield from numeric_leaves(item, child_path(path, index))
    elif isinstance(value, int | float) and not isinstance(value, bool):
        yield path, value


def first_out_of_range(value: Any) -> tuple[str, str] | None:
    """(key path, problem) of the first number below ``value`` (a whole configuration
    mapping) outside its range, or ``None``."""
    for path, number in numeric_leaves(value):
        bound = RANGES.get(range_key(path))
        if bound is None:
            continue
        as_float = finite_float(number)
        if as_float is None or not bound.holds(as_float):
            return path, f"must be in {bound.text()}, got {describe(number)}"
    return None


def check_ranges(document: Document) -> None:
    """Every number of ``document`` whose key is in :data:`RANGES` lies in its range.

    :raises ConfigError: the first one that does not, located at its key.
    """
    found = first_out_of_range(document.value)
    if found is not None:
        raise document.error(*found)
