"""Specification of the virtual rig: drives, plant, injected faults, start pose.

:meth:`RigSpec.from_config_mapping` reads the gateway's whole YAML mapping. The drives take
their defaults from ``joints:`` (what the host believes), and ``rig:`` may override any of
them per drive, so a host/drive mismatch can be simulated. Keys of ``rig:``::

    rig:
      drives:                       # optional; entry i overrides the drive of joints[i]
        - node_id: 1                # CANopen node id (default: joints[i].node_id)
          counts_per_rev: 131072    # encoder increments per motor revolution (joints[i])
          gear_ratio: 100           # motor revolutions per output revolution (joints[i])
          sign: 1                   # +1 / -1: increments and torque vs. the joint angle (joints[i])
          offset: 0.0               # rad at the output axis where the encoder reads 0 (joints[i])
          rated_torque: 0.64        # N·m, motor rated torque, 0x6076 (default 0.64)
          efficiency: 1.0           # gear efficiency in (0, 1] (default 1: host and drive agree)
          max_torque: 469           # ‰ of rated, 0x6072 at power-on (default: torque_limit
                                    #   of joints[i] in ‰, or the EDS default without one)
          sync_timeout: 0.02        # s without SYNC in operation enabled → fault 0x8130; 0 = off
          command_timeout: 0.02     # s without a valid RPDO in operation enabled → 0x8250; 0 = off
          heartbeat_period: 0.1     # s, 0x1017 at power-on (default: the EDS value, 0 = off)
          eds: configs/drives/psmc-sim-drive.eds   # object dictionary (default: the shipped one)
      plant: {...}                  # virtual_bus.plant_params.PlantParams (the paper robot)
      start: [0.0, 0.3]             # start point of the tool, m; joint angles by inverse
                                    #   kinematics of the plant's geometry (default: the
                                    #   trajectory's first point, passed by the gateway)
      faults: [...]                 # drive faults, as in virtual_bus.drive_faults
      bus_faults: [...]             # bus faults, as in virtual_bus.faults

Of ``scenario.events``, the hardware kinds are read here: ``power_cut``, ``encoder_glitch``,
``silent``, ``overtemperature`` (drive faults, :mod:`virtual_bus.drive_faults`) and ``wall``,
``force`` (plant events, :mod:`virtual_bus.plant_params`). Other kinds (``jump``) belong to the
gateway and are skipped. Every bad value or unknown key raises :class:`SpecError` with the
dotted path (``rig.drives[0].efficiency``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from psmc_hil.config_ranges import first_out_of_range
from psmc_hil.eds_file import EdsError, read_eds
from psmc_hil.package_data import SIM_DRIVE_EDS
from virtual_bus.drive_dictionary import REQUIRED_OBJECTS
from virtual_bus.drive_faults import DRIVE_FAULT_KINDS, DriveFault, drive_fault_from_mapping
from virtual_bus.errors import SpecError
from virtual_bus.faults import FaultSpec, faults_from_sequence
from virtual_bus.plant_params import (
    PLANT_EVENT_KINDS,
    PlantEvent,
    PlantParams,
    plant_event_from_mapping,
)

#: The EDS the project ships for the simulated drive (package data when installed).
DEFAULT_EDS = SIM_DRIVE_EDS
#: Motor rated torque of the simulated drive, N·m (0x6076 default of the shipped EDS).
DEFAULT_RATED_TORQUE = 0.64
#: Watchdog defaults, s: 20 cycles of 1 ms.
DEFAULT_TIMEOUT = 0.02

_JOINT_DEFAULTS: dict[str, Any] = {
    "counts_per_rev": 131072,
    "gear_ratio": 100.0,
    "sign": 1,
    "offset": 0.0,
    "torque_limit": None,
}
_DRIVE_KEYS = frozenset(
    {
        "node_id",
        "counts_per_rev",
        "gear_ratio",
        "sign",
        "offset",
        "rated_torque",
        "efficiency",
        "max_torque",
        "sync_timeout",
        "command_timeout",
        "heartbeat_period",
        "eds",
    }
)
_RIG_KEYS = frozenset({"drives", "plant", "start", "faults", "bus_faults"})
#: The sections the rig reads, whose numbers ``psmc_hil.config_ranges`` bounds.
_RANGED = ("joints", "rig", "scenario")


@dataclass(frozen=True)
class DriveSpec:
    """One simulated drive.

    :param node_id: CANopen node id, 1–127.
    :param joint: index of the plant joint the drive moves (its place in ``joints:``).
    :param counts_per_rev: encoder increments per motor revolution.
    :param gear_ratio: motor revolutions per output revolution (> 0).
    :param sign: +1 or −1, increments and torque direction vs. the joint angle.
    :param offset: joint angle at encoder zero, rad.
    :param rated_torque: motor rated torque (0x6076), N·m.
    :param efficiency: gear efficiency, (0, 1].
    :param max_torque: 0x6072 at power-on, ‰ of rated; ``None``: from ``torque_limit``.
    :param torque_limit: the joint's torque limit, N·m at the output (eq. 30), or ``None``.
    :param sync_timeout: SYNC watchdog, s (0 = off).
    :param command_timeout: RPDO watchdog, s (0 = off).
    :param heartbeat_period: 0x1017 at power-on, s; ``None``: the EDS value.
    :param eds: the EDS file.
    """

    node_id: int
    joint: int
    counts_per_rev: int = 131072
    gear_ratio: float = 100.0
    sign: int = 1
    offset: float = 0.0
    rated_torque: float = DEFAULT_RATED_TORQUE
    efficiency: float = 1.0
    max_torque: int | None = None
    torque_limit: float | None = None
    sync_timeout: float = DEFAULT_TIMEOUT
    command_timeout: float = DEFAULT_TIMEOUT
    heartbeat_period: float | None = None
    eds: Path = DEFAULT_EDS

    @classmethod
    def from_mapping(
        cls,
        joint: Mapping[str, Any],
        overrides: Mapping[str, Any],
        index: int,
        *,
        base_dir: Path | None = None,
    ) -> DriveSpec:
        """The drive of ``joints[index]``, with ``rig.drives[index]`` applied.

        :param joint: the ``joints[index]`` mapping (other keys than the drive's are ignored).
        :param overrides: the ``rig.drives[index]`` mapping (may be empty).
        :param index: joint index.
        :param base_dir: directory a relative ``eds`` path is resolved against (default: cwd).
        :raises SpecError: an unknown key in ``overrides`` or a bad value.
        """
        jpath = f"joints[{index}]"
        opath = f"rig.drives[{index}]"
        for key in overrides:
            if key not in _DRIVE_KEYS:
                raise SpecError(f"{opath}.{key}", _unknown(_DRIVE_KEYS))

        def pick(key: str, default: Any) -> tuple[Any, str]:
            if key in overrides:
                return overrides[key], f"{opath}.{key}"
            if key in joint:
                return joint[key], f"{jpath}.{key}"
            return default, f"{jpath}.{key}"

        if "node_id" not in overrides and "node_id" not in joint:
            raise SpecError(f"{jpath}.node_id", "missing")
        node_id = _integer(*pick("node_id", None), low=1, high=127)
        counts = _integer(*pick("counts_per_rev", _JOINT_DEFAULTS["counts_per_rev"]), low=1)
        gear = _number(*pick("gear_ratio", _JOINT_DEFAULTS["gear_ratio"]), positive=True)
        sign_value, sign_path = pick("sign", _JOINT_DEFAULTS["sign"])
        sign = _integer(sign_value, sign_path, low=-1, high=1)
        if sign == 0:
            raise SpecError(sign_path, "must be 1 or -1, got 0")
        offset = _number(*pick("offset", _JOINT_DEFAULTS["offset"]))
        limit_value = joint.get("torque_limit")
        torque_limit = (
            None
            if limit_value is None
            else _number(limit_value, f"{jpath}.torque_limit", positive=True)
        )
        rated = _number(*pick("rated_torque", DEFAULT_RATED_TORQUE), positive=True)
        efficiency = _number(*pick("efficiency", 1.0), positive=True)
        if efficiency > 1.0:
            raise SpecError(f"{opath}.efficiency", f"must be in (0, 1], got {efficiency}")
        max_value, max_path = pick("max_torque", None)
        max_torque = (
            None if max_value is None else _integer(max_value, max_path, low=0, high=0xFFFF)
        )
        sync_timeout = _number(*pick("sync_timeout", DEFAULT_TIMEOUT), low=0.0)
        command_timeout = _number(*pick("command_timeout", DEFAULT_TIMEOUT), low=0.0)
        hb_value, hb_path = pick("heartbeat_period", None)
        heartbeat = None if hb_value is None else _number(hb_value, hb_path, low=0.0, high=65.535)
        eds = DEFAULT_EDS
        if "eds" in overrides:
            raw = overrides["eds"]
            if not isinstance(raw, str) or not raw:
                raise SpecError(f"{opath}.eds", f"must be a file path, got {raw!r}")
            eds = Path(raw) if base_dir is None or Path(raw).is_absolute() else base_dir / raw
            if not eds.exists():
                raise SpecError(f"{opath}.eds", f"no such file: {eds}")
            try:
                read_eds(eds, list(REQUIRED_OBJECTS))
            except EdsError as exc:
                raise SpecError(f"{opath}.eds", f"{raw}: {exc}") from None
        return cls(
            node_id=node_id,
            joint=index,
            counts_per_rev=counts,
            gear_ratio=gear,
            sign=sign,
            offset=offset,
            rated_torque=rated,
            efficiency=efficiency,
            max_torque=max_torque,
            torque_limit=torque_limit,
            sync_timeout=sync_timeout,
            command_timeout=command_timeout,
            heartbeat_period=heartbeat,
            eds=eds,
        )


@dataclass(frozen=True)
class RigSpec:
    """The whole virtual rig.

    :param drives: one per joint, in ``joints:`` order.
    :param plant: the plant's parameters.
    :param faults: drive faults (``rig.faults`` then the scenario's drive events).
    :param plant_events: wall and force events of the scenario.
    :param bus_faults: bus faults for the medium (:mod:`virtual_bus.faults`).
    :param start: start point of the tool, m, or ``None`` (the gateway passes one).
    """

    drives: tuple[DriveSpec, ...]
    plant: PlantParams
    faults: tuple[DriveFault, ...] = ()
    plant_events: tuple[PlantEvent, ...] = ()
    bus_faults: tuple[FaultSpec, ...] = ()
    start: tuple[float, float] | None = None

    @classmethod
    def from_config_mapping(
        cls, config: Mapping[str, Any], *, base_dir: Path | None = None
    ) -> RigSpec:
        """Read the rig from the gateway's whole configuration mapping.

        :param config: the YAML mapping (``joints``, ``rig``, ``scenario`` are read).
        :param base_dir: directory relative file paths are resolved against (default: cwd).
        :raises SpecError: a bad value or an unknown key in ``rig:`` or in a hardware event, or a
            number outside its range (:data:`psmc_hil.config_ranges.RANGES`).
        """
        found = first_out_of_range({k: config[k] for k in _RANGED if k in config})
        if found is not None:
            raise SpecError(*found)
        joints = config.get("joints")
        if not isinstance(joints, Sequence) or isinstance(joints, str) or not joints:
            raise SpecError("joints", "must be a non-empty list of joints")
        rig = config.get("rig") or {}
        if not isinstance(rig, Mapping):
            raise SpecError("rig", "must be a mapping")
        for key in rig:
            if key not in _RIG_KEYS:
                raise SpecError(f"rig.{key}", _unknown(_RIG_KEYS))
        overrides = _list(rig.get("drives"), "rig.drives")
        if len(overrides) > len(joints):
            raise SpecError("rig.drives", f"has {len(overrides)} entries for {len(joints)} joints")
        drives = []
        for i, joint in enumerate(joints):
            if not isinstance(joint, Mapping):
                raise SpecError(f"joints[{i}]", "must be a mapping")
            over = overrides[i] if i < len(overrides) else {}
            if not isinstance(over, Mapping):
                raise SpecError(f"rig.drives[{i}]", "must be a mapping")
            drives.append(DriveSpec.from_mapping(joint, over, i, base_dir=base_dir))
        ids = [d.node_id for d in drives]
        for i, node_id in enumerate(ids):
            if node_id in ids[:i]:
                raise SpecError(f"rig.drives[{i}].node_id", f"node id {node_id} is used twice")
        plant_raw = rig.get("plant") or {}
        if not isinstance(plant_raw, Mapping):
            raise SpecError("rig.plant", "must be a mapping")
        plant = PlantParams.from_mapping(plant_raw, "rig.plant")
        located: list[tuple[DriveFault, str]] = []
        for i, item in enumerate(_list(rig.get("faults"), "rig.faults")):
            path = f"rig.faults[{i}]"
            located.append((drive_fault_from_mapping(item, path), path))
        plant_events = []
        scenario = config.get("scenario") or {}
        events = scenario.get("events") if isinstance(scenario, Mapping) else None
        for i, event in enumerate(_list(events, "scenario.events")):
            path = f"scenario.events[{i}]"
            kind = event.get("kind") if isinstance(event, Mapping) else None
            if kind in DRIVE_FAULT_KINDS:
                located.append((drive_fault_from_mapping(event, path), path))
            elif kind in PLANT_EVENT_KINDS:
                plant_events.append(plant_event_from_mapping(event, path))
        for fault, path in located:
            if fault.joint is not None and fault.joint >= len(drives):
                raise SpecError(f"{path}.joint", f"no joint {fault.joint} ({len(drives)} joints)")
        bus_faults = faults_from_sequence(rig.get("bus_faults"), "rig.bus_faults")
        return cls(
            drives=tuple(drives),
            plant=plant,
            faults=tuple(fault for fault, _ in located),
            plant_events=tuple(plant_events),
            bus_faults=bus_faults,
            start=_point(rig.get("start"), "rig.start"),
        )


def _unknown(allowed: frozenset[str]) -> str:
    return f"unknown key (allowed: {', '.join(sorted(allowed))})"


def _list(value: Any, path: str) -> Sequence[Any]:
    if value is None:
        return ()
    if not isinstance(value, Sequence) or isinstance(value, str):
        raise SpecError(path, f"must be a list, got {type(value).__name__}")
    return value


def _number(
    value: Any,
    path: str,
    *,
    positive: bool = False,
    low: float | None = None,
    high: float | None = None,
) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise SpecError(path, f"must be a number, got {value!r}")
    try:
        number = float(value)
    except OverflowError:  # an int beyond 1.8e308
        number = math.inf
    if not math.isfinite(number):
        raise SpecError(path, f"must be finite, got {_shown(value)}")
    if positive and number <= 0.0:
        raise SpecError(path, f"must be > 0, got {value!r}")
    if low is not None and number < low:
        raise SpecError(path, f"must be >= {low}, got {value!r}")
    if high is not None and number > high:
        raise SpecError(path, f"must be <= {high}, got {value!r}")
    return number


def _shown(value: Any) -> str:
    """``repr(value)``, but an integer of hundreds of digits as its order of magnitude."""
    if isinstance(value, int) and value.bit_length() > 64:
        return f"an integer of about 10^{int(value.bit_length() * math.log10(2))}"
    return repr(value)


def _integer(value: Any, path: str, *, low: int | None = None, high: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise SpecError(path, f"must be an integer, got {value!r}")
    if low is not None and value < low:
        raise SpecError(path, f"must be >= {low}, got {_shown(value)}")
    if high is not None and value > high:
        raise SpecError(path, f"must be <= {high}, got {_shown(value)}")
    return value


def _point(value: Any, path: str) -> tuple[float, float] | None:
    if value is None:
        return None
    if not isinstance(value, Sequence) or isinstance(value, str) or len(value) != 2:
        raise SpecError(path, f"must be a point [x, y] in m, got {value!r}")
    return (_number(value[0], f"{path}[0]"), _number(value[1], f"{path}[1]"))
