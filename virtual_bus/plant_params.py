"""Parameters of the simulated manipulator and its environment (walls, external forces).

Frozen dataclasses, each read from a YAML mapping by ``from_mapping(mapping, path)``, which
raises :class:`~virtual_bus.errors.SpecError` with the dotted key path of the bad value.
Units are SI at the output axes (after the harmonic drive) unless a name says otherwise. The
defaults describe the paper's robot (Section IV, Fig. 6); docs/plant.md gives the physical
reason for each value.

Keys of ``rig.plant``::

    geometry: {base_separation: 0.3, proximal: 0.6, distal: 0.9}   # m; a number or [left, right]
    gear_ratio: 100              # harmonic drive reduction, motor rev per output rev
    rotor_inertia: 4.5e-5        # kg·m² at the motor shaft: rotor + wave generator
    proximal_mass: 1.0           # kg per proximal link (number or [left, right])
    distal_mass: 0.8             # kg per distal link (number or [left, right])
    tip_mass: 0.5                # kg, end effector at the tip joint
    coulomb_friction: 8.0        # N·m at the output axis, while sliding
    stiction: 10.0               # N·m at the output axis, break-away (>= coulomb_friction)
    viscous_friction: 1.0        # N·m·s/rad at the output axis
    torque_time_constant: 5.0e-4 # s, first-order rise of the drive's torque (current loop)
    substep: 1.0e-4              # s, integration sub-step (<= 1e-4: at least 10 kHz)
    config_update_substeps: 10   # sub-steps between evaluations of M(q), J(q), J̇q̇ terms
    joint_limits: [[1.5708, 3.4907], [-0.3491, 1.5708]]   # rad, mechanical stops [low, high]
                                 #   per joint (90°…200°, −20°…90°); null: none
    wall: {...}                  # optional, a Wall (below), present for the whole run
    external_force: {...}        # optional, a ForceWindow (below)

Plant events (``scenario.events`` entries, and the two optional keys above)::

    {kind: wall, point: [x, y], normal: [nx, ny], stiffness: 5.0e4, damping: 100.0,
     start: 1.0, end: 2.0}       # start/end optional: the wall is there in [start, end) s
    {kind: force, start: 1.0, end: 1.5, force: [fx, fy]}   # N at the tip in [start, end) s

Times of walls and forces are seconds of scenario time (see
:meth:`virtual_bus.plant.FiveBarPlant.start_scenario`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any, Self

from psmc_hil.errors import ParameterError
from psmc_hil.kinematics import PAPER_FIVE_BAR, FiveBarGeometry
from virtual_bus.errors import SpecError
from virtual_bus.spec_keys import check_keys

Pair = tuple[float, float]


def _number(value: Any, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise SpecError(path, f"must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise SpecError(path, f"must be finite, got {value!r}")
    return value


def _positive(value: Any, path: str) -> float:
    value = _number(value, path)
    if value <= 0.0:
        raise SpecError(path, f"must be > 0, got {value!r}")
    return value


def _non_negative(value: Any, path: str) -> float:
    value = _number(value, path)
    if value < 0.0:
        raise SpecError(path, f"must be >= 0, got {value!r}")
    return value


def _vector(value: Any, path: str) -> Pair:
    if isinstance(value, str | bytes | Mapping) or not hasattr(value, "__len__"):
        raise SpecError(path, f"must be a list of two numbers, got {value!r}")
    if len(value) != 2:
        raise SpecError(path, f"must hold two numbers, got {len(value)}")
    return _number(value[0], f"{path}[0]"), _number(value[1], f"{path}[1]")


def _side_pair(value: Any, path: str) -> Pair:
    """A per-side value: one number for both sides, or [left, right]."""
    if isinstance(value, int | float) and not isinstance(value, bool):
        number = _number(value, path)
        return number, number
    return _vector(value, path)


def _rebase(err: SpecError, path: str) -> SpecError:
    """The same error with ``path`` in front of its (relative) path."""
    return SpecError(f"{path}.{err.path}", err.problem)


@dataclass(frozen=True, slots=True)
class Wall:
    """A half-plane obstacle: free space is n·(p − point) ≥ 0.

    When the tip penetrates by δ = −n·(p − point) > 0 it pushes back along n with
    F = max(0, k δ − c n·ṗ) (spring-damper; it never pulls the tip in).

    :param point: a point of the wall surface, m.
    :param normal: direction out of the wall into free space (normalised here; not zero).
    :param stiffness: k, N/m (> 0).
    :param damping: c, N·s/m (≥ 0).
    :param start: scenario time the wall appears, s; ``None``: from the beginning.
    :param end: scenario time it vanishes, s (> start); ``None``: never.
    :raises SpecError: a bad value (path relative to the wall).
    """

    point: Pair
    normal: Pair
    stiffness: float = 5.0e4
    damping: float = 100.0
    start: float | None = None
    end: float | None = None

    def __post_init__(self) -> None:
        point = _vector(self.point, "point")
        nx, ny = _vector(self.normal, "normal")
        norm = math.hypot(nx, ny)
        if norm == 0.0:
            raise SpecError("normal", "must not be the zero vector")
        object.__setattr__(self, "point", point)
        object.__setattr__(self, "normal", (nx / norm, ny / norm))
        object.__setattr__(self, "stiffness", _positive(self.stiffness, "stiffness"))
        object.__setattr__(self, "damping", _non_negative(self.damping, "damping"))
        _check_window(self.start, self.end, required=False)

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any], path: str) -> Self:
        """Read ``{point, normal, stiffness?, damping?, start?, end?}`` (``kind`` allowed).

        :raises SpecError: unknown key, missing or bad value.
        """
        check_keys(mapping, path, _WALL_KEYS)
        for key in ("point", "normal"):
            if key not in mapping:
                raise SpecError(f"{path}.{key}", "missing")
        kwargs = {key: mapping[key] for key in _WALL_KEYS - {"kind"} if key in mapping}
        try:
            return cls(**kwargs)
        except SpecError as err:
            raise _rebase(err, path) from None


@dataclass(frozen=True, slots=True)
class ForceWindow:
    """A constant external force at the tip during [start, end) s of scenario time.

    :param start: s (≥ 0).
    :param end: s (> start).
    :param force: (fx, fy), N.
    :raises SpecError: a bad value (path relative to the window).
    """

    start: float
    end: float
    force: Pair

    def __post_init__(self) -> None:
        object.__setattr__(self, "force", _vector(self.force, "force"))
        _check_window(self.start, self.end, required=True)

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any], path: str) -> Self:
        """Read ``{start, end, force}`` (``kind`` allowed).

        :raises SpecError: unknown key, missing or bad value.
        """
        check_keys(mapping, path, _FORCE_KEYS)
        for key in ("start", "end", "force"):
            if key not in mapping:
                raise SpecError(f"{path}.{key}", "missing")
        try:
            return cls(start=mapping["start"], end=mapping["end"], force=mapping["force"])
        except SpecError as err:
            raise _rebase(err, path) from None


_WALL_KEYS = frozenset({"kind", "point", "normal", "stiffness", "damping", "start", "end"})
_FORCE_KEYS = frozenset({"kind", "start", "end", "force"})


def _check_window(start: Any, end: Any, *, required: bool) -> None:
    if required or start is not None:
        _non_negative(start, "start")
    if required or end is not None:
        _non_negative(end, "end")
    if start is not None and end is not None and end <= start:
        raise SpecError("end", f"must be after start ({start} s), got {end}")


PlantEvent = Wall | ForceWindow
#: ``kind`` of a scenario event → its class.
PLANT_EVENT_KINDS: dict[str, type[Wall] | type[ForceWindow]] = {
    "wall": Wall,
    "force": ForceWindow,
}


def plant_event_from_mapping(mapping: Any, path: str) -> PlantEvent:
    """Read one plant event ``{kind: wall | force, ...}`` of ``scenario.events``.

    :raises SpecError: not a mapping, unknown kind, unknown key, missing or bad value.
    """
    if not isinstance(mapping, Mapping):
        raise SpecError(path, f"must be a mapping, got {type(mapping).__name__}")
    kind = mapping.get("kind")
    spec_type = PLANT_EVENT_KINDS.get(kind) if isinstance(kind, str) else None
    if spec_type is None:
        raise SpecError(f"{path}.kind", f"must be one of {', '.join(PLANT_EVENT_KINDS)}")
    return spec_type.from_mapping(mapping, path)


#: Mechanical stops of the paper's five-bar, rad: q0 ∈ [90°, 200°], q1 ∈ [−20°, 90°]. The
#: figure-eight uses q0 ∈ [120°, 167°], q1 ∈ [13°, 60°]; inside the box the singularity
#: measure stays ≥ 0.17 (its minimum is both proximal links vertical).
PAPER_JOINT_LIMITS: tuple[Pair, Pair] = (
    (math.radians(90.0), math.radians(200.0)),
    (math.radians(-20.0), math.radians(90.0)),
)


@dataclass(frozen=True, slots=True)
class PlantParams:
    """Rigid-body, actuator and friction parameters of the simulated five-bar.

    Defaults: the paper's robot (docs/plant.md). The geometry is the plant's own, so it may
    differ from the controller's kinematics (a model mismatch).

    :raises SpecError: a bad value (path relative to the parameters, e.g. ``gear_ratio``).
    """

    geometry: FiveBarGeometry = PAPER_FIVE_BAR
    gear_ratio: float = 100.0
    rotor_inertia: float = 4.5e-5
    proximal_mass: Pair = (1.0, 1.0)
    distal_mass: Pair = (0.8, 0.8)
    tip_mass: float = 0.5
    coulomb_friction: float = 8.0
    stiction: float = 10.0
    viscous_friction: float = 1.0
    torque_time_constant: float = 5.0e-4
    substep: float = 1.0e-4
    config_update_substeps: int = 10
    joint_limits: tuple[Pair, Pair] | None = PAPER_JOINT_LIMITS
    wall: Wall | None = None
    external_force: ForceWindow | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.geometry, FiveBarGeometry):
            raise SpecError("geometry", "must be a FiveBarGeometry")
        set_ = object.__setattr__
        set_(self, "gear_ratio", _positive(self.gear_ratio, "gear_ratio"))
        set_(self, "rotor_inertia", _positive(self.rotor_inertia, "rotor_inertia"))
        for name in ("proximal_mass", "distal_mass"):
            left, right = _side_pair(getattr(self, name), name)
            set_(
                self, name, (_non_negative(left, f"{name}[0]"), _non_negative(right, f"{name}[1]"))
            )
        set_(self, "tip_mass", _non_negative(self.tip_mass, "tip_mass"))
        coulomb = _non_negative(self.coulomb_friction, "coulomb_friction")
        stiction = _non_negative(self.stiction, "stiction")
        if stiction < coulomb:
            raise SpecError(
                "stiction", f"must be >= coulomb_friction ({coulomb} N·m), got {stiction}"
            )
        set_(self, "coulomb_friction", coulomb)
        set_(self, "stiction", stiction)
        set_(self, "viscous_friction", _non_negative(self.viscous_friction, "viscous_friction"))
        set_(
            self,
            "torque_time_constant",
            _non_negative(self.torque_time_constant, "torque_time_constant"),
        )
        substep = _positive(self.substep, "substep")
        if not 1e-6 <= substep <= 1e-4:
            raise SpecError("substep", f"must be in [1e-6, 1e-4] s (>= 10 kHz), got {substep}")
        if abs(substep * 1e9 - round(substep * 1e9)) > 1e-6:
            raise SpecError("substep", f"must be a whole number of ns, got {substep}")
        set_(self, "substep", substep)
        n = self.config_update_substeps
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 100:
            raise SpecError("config_update_substeps", f"must be an integer in [1, 100], got {n!r}")
        if self.joint_limits is not None:
            set_(self, "joint_limits", _limits(self.joint_limits, "joint_limits"))
        if self.wall is not None and not isinstance(self.wall, Wall):
            raise SpecError("wall", "must be a Wall")
        if self.external_force is not None and not isinstance(self.external_force, ForceWindow):
            raise SpecError("external_force", "must be a ForceWindow")

    @property
    def substep_ns(self) -> int:
        """The integration sub-step, ns."""
        return round(self.substep * 1e9)

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any], path: str) -> Self:
        """Read ``rig.plant`` (module docstring); missing keys keep their defaults.

        :param path: dotted path of ``mapping`` in the configuration, e.g. ``rig.plant``.
        :raises SpecError: unknown key, wrong type or value out of range, with its path.
        """
        check_keys(mapping, path, _PLANT_KEYS)
        kwargs: dict[str, Any] = {}
        for key, value in mapping.items():
            if key == "geometry":
                kwargs[key] = _geometry_from_mapping(value, f"{path}.geometry")
            elif key == "wall":
                kwargs[key] = None if value is None else Wall.from_mapping(value, f"{path}.wall")
            elif key == "external_force":
                kwargs[key] = (
                    None
                    if value is None
                    else ForceWindow.from_mapping(value, f"{path}.external_force")
                )
            else:
                kwargs[key] = value
        try:
            return cls(**kwargs)
        except SpecError as err:
            raise _rebase(err, path) from None


def _limits(value: Any, path: str) -> tuple[Pair, Pair]:
    if isinstance(value, str | bytes | Mapping) or not hasattr(value, "__len__") or len(value) != 2:
        raise SpecError(path, f"must be two [low, high] pairs (rad), got {value!r}")
    pairs = []
    for i, pair in enumerate(value):
        lo, hi = _vector(pair, f"{path}[{i}]")
        if hi <= lo:
            raise SpecError(f"{path}[{i}]", f"high stop must exceed low stop, got [{lo}, {hi}]")
        pairs.append((lo, hi))
    return pairs[0], pairs[1]


_PLANT_KEYS = frozenset(f.name for f in fields(PlantParams))
_GEOMETRY_KEYS = frozenset({"base_separation", "proximal", "distal"})


def _geometry_from_mapping(mapping: Any, path: str) -> FiveBarGeometry:
    check_keys(mapping, path, _GEOMETRY_KEYS)
    default = PAPER_FIVE_BAR
    d = _number(mapping.get("base_separation", default.base_separation), f"{path}.base_separation")
    proximal = _side_pair(mapping.get("proximal", default.proximal), f"{path}.proximal")
    distal = _side_pair(mapping.get("distal", default.distal), f"{path}.distal")
    try:
        return FiveBarGeometry(base_separation=d, proximal=proximal, distal=distal)
    except ParameterError as err:
        raise SpecError(path, str(err)) from None
