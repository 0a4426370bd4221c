"""The gateway's configuration: YAML → frozen dataclasses, validated on load.

:func:`load_config` reads a file, :func:`parse_config` a string (e.g. the resolved YAML
stored in an MCAP log). Either returns a :class:`Config` or raises
:class:`~psmc_hil.errors.ConfigError` whose ``str()`` is one line::

    configs/x.yaml:12: controller.K: must be > 0, got -5

Every key, its unit and default is documented in ``docs/configuration.md``. Relative paths
(``log.path``, ``drives.eds``, ``base``) are resolved against the directory of the file they
are written in. A file may start from another with ``base: other.yaml``: mappings merge key
by key, anything else (lists included) is replaced.
"""

from __future__ import annotations

import dataclasses
import math
import os.path
import string
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from types import MappingProxyType
from typing import Any, ClassVar

import yaml

from psmc_hil.config_schema import (
    Document,
    Section,
    Where,
    check_number,
    child_path,
    describe,
    display_name,
    merge_documents,
    parse_document,
    read_document,
)
from psmc_hil.errors import HilError

VIRTUAL_INTERFACE = "virtual_bus"
"""The python-can interface name of the virtual rig's bus."""

HARDWARE_EVENT_KINDS = ("power_cut", "wall", "force", "encoder_glitch", "silent", "overtemperature")
"""Scenario events the virtual rig carries out (validated by ``virtual_bus.spec``)."""

GATEWAY_EVENT_KINDS = ("jump",)
"""Scenario events the gateway itself carries out."""

LOG_PLACEHOLDERS = ("time", "name")
"""Placeholders of ``log.path``: ``{time}`` UTC start time, ``{name}`` config file stem."""

KINEMATICS = ("five_bar", "serial_2link")
"""Values of ``robot.kinematics``."""

DOF = 2
"""Actuated joints of either kinematics (planar 2-DOF)."""


# --------------------------------------------------------------------------- sections


@dataclass(frozen=True, kw_only=True)
class BusConfig:
    """``bus:`` the python-can bus.

    :param interface: python-can interface name (``socketcan``, ``virtual_bus``, ...).
    :param channel: python-can channel (``can0``; the medium name on the virtual bus).
    :param bitrate: bit/s.
    :param options: extra keyword arguments for ``can.Bus`` (scalars only).
    """

    interface: str
    channel: str
    bitrate: int = 1_000_000
    options: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))


@dataclass(frozen=True, kw_only=True)
class LoopConfig:
    """``loop:`` the cyclic loop and its real-time options.

    :param period: cycle period T, s.
    :param sync: who produces SYNC: ``gateway`` (user space, absolute deadlines) or
        ``kernel`` (python-can ``send_periodic``).
    :param feedback_deadline: feedback is awaited until this long after SYNC, s.
    :param sleep_margin: wake up this long before a deadline, then spin, s.
    :param spin: busy-wait the last ``sleep_margin`` before a deadline, and poll for feedback
        without sleeping (real time).
    :param priority: SCHED_FIFO priority 1..99, or ``None`` for the default scheduler.
    :param mlockall: lock the process memory.
    :param cpu: pin the loop to this CPU, or ``None``.
    """

    period: float = 0.001
    sync: str = "gateway"
    feedback_deadline: float = 0.00055
    sleep_margin: float = 0.0002
    spin: bool = True
    priority: int | None = None
    mlockall: bool = False
    cpu: int | None = None


@dataclass(frozen=True, kw_only=True)
class RobotConfig:
    """``robot:`` the kinematics of the manipulator.

    :param kinematics: ``five_bar`` or ``serial_2link``.
    :param geometry: ``psmc_hil.kinematics.FiveBarGeometry`` for ``five_bar``, the
        ``Serial2Link`` parameters for ``serial_2link``.
    """

    kinematics: str
    geometry: Any

    def build(self, singular_threshold: float | None = None) -> Any:
        """The kinematics object (``FiveBar`` or ``Serial2Link``) of this configuration.

        :param singular_threshold: poses at or below this singularity measure raise
            ``SingularPoseError``, in (0, 1); ``None``: the kinematics' default.
        :raises ParameterError: the threshold is outside (0, 1).
        """
        from psmc_hil import kinematics

        extra = {} if singular_threshold is None else {"singular_threshold": singular_threshold}
        if self.kinematics == "five_bar":
            return kinematics.FiveBar(self.geometry, **extra)
        return kinematics.Serial2Link(
            self.geometry.l1, self.geometry.l2, elbow=self.geometry.elbow, **extra
        )

    def build_for_check(self) -> Any:
        """The kinematics with a negligible singular threshold: ``inverse`` raises only for
        unreachable poses, and the caller compares :meth:`singularity` with its own limit."""
        return self.build(singular_threshold=1e-9)


@dataclass(frozen=True, kw_only=True)
class JointConfig:
    """One entry of ``joints:`` (in Jacobian column order).

    :param name: joint name (unique).
    :param node_id: CANopen node id 1..127 (unique).
    :param counts_per_rev: motor encoder increments per motor revolution.
    :param gear_ratio: motor revolutions per output revolution.
    :param sign: +1 or −1: direction of the output axis relative to the encoder.
    :param offset: output-axis angle at encoder position 0, rad.
    :param torque_limit: output-axis torque limit of eq. 30, N·m.
    :param efficiency: gear efficiency in (0, 1]: output torque = motor torque · gear · efficiency.
    """

    name: str
    node_id: int
    counts_per_rev: int
    gear_ratio: float
    sign: int = 1
    offset: float = 0.0
    torque_limit: float
    efficiency: float = 1.0


@dataclass(frozen=True, kw_only=True)
class LimitsConfig:
    """``controller.limits:`` the allowable force sets (eq. 31).

    :param force_norm: Cartesian force limit F of eq. 29c, N; ``None``: not applied.
    :param joint_torque: apply the per-joint torque box of eq. 30 (``joints[].torque_limit``).
    """

    force_norm: float | None = None
    joint_torque: bool = True


@dataclass(frozen=True, kw_only=True)
class ControllerConfig:
    """``controller:`` PSMC gains (eq. 29, Table I).

    :param K: proportional gain, N/m.
    :param B: derivative gain, N·s/m.
    :param L: integral gain, N/(m·s).
    :param H: sliding-surface time constant, s.
    :param limits: the allowable force sets.
    """

    K: float
    B: float
    L: float
    H: float
    limits: LimitsConfig = field(default_factory=LimitsConfig)


@dataclass(frozen=True, kw_only=True)
class FigureEightConfig:
    """``trajectory: {kind: figure_eight}``: the paper's Section IV reference.

    :param Ax: x amplitude, m.
    :param Ay: y amplitude, m.
    :param Lambda: period Λ, s (the paper's text says 3 s; its time marks need 6 s).
    :param center: centre of the figure, m; default ``psmc_hil.kinematics.PAPER_CENTER``.
    """

    kind: ClassVar[str] = "figure_eight"
    Ax: float = 0.25
    Ay: float = 0.15
    Lambda: float = 6.0
    center: tuple[float, float]

    def build(self) -> Any:
        """The ``psmc_hil.trajectory.FigureEight``."""
        from psmc_hil import trajectory

        return trajectory.FigureEight(self.Ax, self.Ay, self.Lambda, self.center)


@dataclass(frozen=True, kw_only=True)
class HoldConfig:
    """``trajectory: {kind: hold}``: stay at one point.

    :param point: the point, m.
    """

    kind: ClassVar[str] = "hold"
    point: tuple[float, float]

    def build(self) -> Any:
        """The ``psmc_hil.trajectory.Hold``."""
        from psmc_hil import trajectory

        return trajectory.Hold(self.point)


@dataclass(frozen=True, kw_only=True)
class StepConfig:
    """``trajectory: {kind: step}``: ``before`` until ``t_step``, then ``after``.

    :param before: point before the step, m.
    :param after: point from the step on, m.
    :param t_step: time of the step, s (experiment time).
    """

    kind: ClassVar[str] = "step"
    before: tuple[float, float]
    after: tuple[float, float]
    t_step: float

    def build(self) -> Any:
        """The ``psmc_hil.trajectory.Step``."""
        from psmc_hil import trajectory

        return trajectory.Step(self.before, self.after, self.t_step)


TrajectoryConfig = FigureEightConfig | HoldConfig | StepConfig
"""One of the trajectory kinds."""


@dataclass(frozen=True, kw_only=True)
class JumpEvent:
    """``{kind: jump, t, offset}``: from ``t`` (s) on, p_d is offset by ``offset`` (m)."""

    kind: ClassVar[str] = "jump"
    t: float
    offset: tuple[float, float]


@dataclass(frozen=True, kw_only=True)
class HardwareEvent:
    """An event the virtual rig carries out (power cut, wall, force, faults).

    Its fields are validated by ``virtual_bus.spec``; they are kept here as written.

    :param kind: one of :data:`HARDWARE_EVENT_KINDS`.
    :param fields: the other keys of the event, as written.
    """

    kind: str
    fields: Mapping[str, Any]

    @property
    def window(self) -> tuple[float, float] | None:
        """``(start, end)`` in s when the event has a time window, else ``None``."""
        start, end = self.fields.get("start"), self.fields.get("end")
        if isinstance(start, int | float) and isinstance(end, int | float):
            return (float(start), float(end))
        return None


ScenarioEvent = JumpEvent | HardwareEvent
"""One entry of ``scenario.events``."""


@dataclass(frozen=True, kw_only=True)
class ScenarioConfig:
    """``scenario:`` what happens during the run.

    :param duration: length of the run, s.
    :param t0: experiment time of the first cycle, s.
    :param seed: seed of every random choice (noise, faults).
    :param events: the scenario events, in the order written.
    """

    duration: float = 9.0
    t0: float = -1.0
    seed: int = 0
    events: tuple[ScenarioEvent, ...] = ()

    @property
    def power_cuts(self) -> tuple[tuple[float, float], ...]:
        """The ``(start, end)`` windows of the ``power_cut`` events, s."""
        return tuple(
            e.window
            for e in self.events
            if isinstance(e, HardwareEvent) and e.kind == "power_cut" and e.window is not None
        )

    @property
    def jumps(self) -> tuple[JumpEvent, ...]:
        """The ``jump`` events."""
        return tuple(e for e in self.events if isinstance(e, JumpEvent))


@dataclass(frozen=True, kw_only=True)
class DrivesConfig:
    """``drives:`` host side of the CiA 402 drives.

    :param eds: EDS file of the drives (absolute), or ``None``.
    :param tpdo2: also map TPDO2 (velocity actual).
    :param heartbeat_period: heartbeat producer time written to 0x1017, s.
    :param heartbeat_timeout: a drive silent this long is lost, s.
    :param sdo_timeout: one SDO transfer, s.
    :param bootup_timeout: waiting for a boot-up message, s.
    :param step_timeout: one bring-up step (e.g. a CiA 402 state transition), s.
    :param on_fault: ``safe_stop`` or ``reset`` (try a fault reset, then safe stop).
    :param reset_retries: fault resets tried before the safe stop.
    :param bus_load_ceiling: largest accepted bus load of the configuration, fraction.
    """

    eds: Path | None = None
    tpdo2: bool = False
    heartbeat_period: float = 0.05
    heartbeat_timeout: float = 0.15
    sdo_timeout: float = 0.5
    bootup_timeout: float = 2.0
    step_timeout: float = 1.0
    on_fault: str = "safe_stop"
    reset_retries: int = 3
    bus_load_ceiling: float = 0.8


@dataclass(frozen=True, kw_only=True)
class WatchdogsConfig:
    """``watchdogs:`` thresholds of the safe stop.

    :param feedback_missing_cycles: consecutive cycles without a drive's feedback.
    :param max_motor_speed: fastest a motor can turn, rad/s at the motor; an encoder step
        beyond it in one period is a glitch.
    :param overrun_streak: consecutive cycles whose commands missed the next SYNC.
    :param singularity_min: smallest accepted kinematic conditioning measure, in [0, 1).
    """

    feedback_missing_cycles: int = 3
    max_motor_speed: float = 650.0
    overrun_streak: int = 20
    singularity_min: float = 0.05


@dataclass(frozen=True, kw_only=True)
class LogConfig:
    """``log:`` the MCAP log.

    :param path: output file template (absolute) with ``{time}`` / ``{name}`` placeholders.
    :param queue_size: entries of the bounded queue between the loop and the writer.
    :param flush_interval: longest time between chunk flushes, s.
    """

    path: str = "runs/{time}.mcap"
    queue_size: int = 65536
    flush_interval: float = 0.25


# --------------------------------------------------------------------------- the whole


@dataclass(frozen=True, kw_only=True)
class Config:
    """A validated configuration. Build it with :func:`load_config` or :func:`parse_config`.

    :param rig: the ``virtual_bus.spec.RigSpec`` of the virtual rig; ``None`` when the file
        has no ``rig:`` section and ``bus.interface`` is not ``virtual_bus``.
    :param rig_section: the ``rig:`` mapping as written (for :meth:`resolved_yaml`), or ``None``.
    :param source_path: the file it was loaded from (not compared: two files configuring the
        same run compare equal).
    """

    bus: BusConfig
    loop: LoopConfig
    robot: RobotConfig
    joints: tuple[JointConfig, ...]
    controller: ControllerConfig
    trajectory: TrajectoryConfig
    scenario: ScenarioConfig
    drives: DrivesConfig
    watchdogs: WatchdogsConfig
    rig: Any = None
    rig_section: Mapping[str, Any] | None = field(default=None, repr=False)
    log: LogConfig
    source_path: Path = field(compare=False)

    @property
    def is_virtual(self) -> bool:
        """Whether the configured bus is the virtual rig's."""
        return self.bus.interface == VIRTUAL_INTERFACE

    def to_mapping(self) -> dict[str, Any]:
        """The resolved configuration as plain YAML values (every default filled in)."""
        mapping: dict[str, Any] = {
            "bus": _plain(self.bus),
            "loop": _plain(self.loop),
            "robot": {
                "kinematics": self.robot.kinematics,
                self.robot.kinematics: _plain(self.robot.geometry),
            },
            "joints": [_plain(j) for j in self.joints],
            "controller": _plain(self.controller),
            "trajectory": {"kind": self.trajectory.kind, **_plain(self.trajectory)},
            "scenario": {
                **_plain(self.scenario),
                "events": [_event_mapping(e) for e in self.scenario.events],
            },
            "drives": _plain(self.drives),
            "watchdogs": _plain(self.watchdogs),
        }
        if self.rig_section is not None:
            mapping["rig"] = _plain(self.rig_section)
        mapping["log"] = _plain(self.log)
        return mapping

    def resolved_yaml(self) -> str:
        """The resolved configuration as YAML; :func:`parse_config` of it gives an equal Config."""
        return yaml.safe_dump(
            self.to_mapping(), sort_keys=False, allow_unicode=True, default_flow_style=None
        )

    def build_law(self, n: int = 2) -> Any:
        """The ``psmc_hil.control.Psmc`` law of this configuration, n Cartesian dimensions,
        with the allowable set of ``controller.limits``: the norm ball of eq. 29c, the joint
        torque box of eq. 30, both (their intersection, eq. 31), or none.
        """
        from psmc_hil import control

        c = self.controller
        params = control.PsmcParams(K=c.K, B=c.B, L=c.L, H=c.H, T=self.loop.period)
        sets: list[control.AllowableSet] = []
        if c.limits.force_norm is not None:
            sets.append(control.NormBall(c.limits.force_norm))
        if c.limits.joint_torque:
            sets.append(control.JointTorqueBox([j.torque_limit for j in self.joints]))
        allowable = None if not sets else sets[0] if len(sets) == 1 else control.Intersection(*sets)
        return control.Psmc(params, allowable, n)

    def output_path(self, started: datetime) -> Path:
        """``log.path`` with ``{time}`` (``started`` as UTC ``YYYYmmddTHHMMSSZ``) and ``{name}``
        (the configuration file's stem) filled in.
        """
        stamp = started.astimezone(UTC).strftime("%Y%m%dT%H%M%SZ")
        return Path(self.log.path.format(time=stamp, name=self.source_path.stem))

    def with_overrides(
        self,
        *,
        duration: float | None = None,
        seed: int | None = None,
        log_path: Path | None = None,
    ) -> Config:
        """A copy with command-line overrides applied and validated like the file.

        :param duration: ``scenario.duration``, s.
        :param seed: ``scenario.seed``.
        :param log_path: ``log.path`` (relative: to the current directory; placeholders allowed).
        :raises ConfigError: an override is out of range.
        """
        mapping = self.to_mapping()
        if duration is not None:
            mapping["scenario"]["duration"] = duration
        if seed is not None:
            mapping["scenario"]["seed"] = seed
        if log_path is not None:
            mapping["log"]["path"] = str(_absolute(Path(log_path)))
        origin = Where(
            f"{display_name(self.source_path)} (with overrides)", None, self.source_path.parent
        )
        document = Document(value=mapping, where={"": origin})
        return _build(document, self.source_path, check_files=True, force_virtual=False)


def _absolute(path: Path) -> Path:
    """``path`` made absolute (against the current directory) with ``..`` folded, links kept."""
    return Path(os.path.normpath(path.absolute()))


def _plain(value: Any) -> Any:
    """Dataclasses, tuples, paths and mappings → plain YAML values."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value


def _event_mapping(event: ScenarioEvent) -> dict[str, Any]:
    if isinstance(event, JumpEvent):
        return {"kind": event.kind, "t": event.t, "offset": list(event.offset)}
    return {"kind": event.kind, **_plain(event.fields)}


# --------------------------------------------------------------------------- loading


def load_config(path: Path | str, *, check_files: bool = True, virtual: bool = False) -> Config:
    """Read and validate a configuration file.

    :param path: the YAML file; it is named as given in error messages.
    :param check_files: check that referenced input files (``drives.eds``) exist.
    :param virtual: validate it for a run on the virtual rig (``--virtual``): ``bus.interface``
        becomes ``virtual_bus`` (channel kept, ``bus.options`` dropped), so the rig
        specification is built and the rig's scenario events are allowed.
    :raises ConfigError: any problem, in one line: file, line, key path, problem.
    """
    source = Path(path)
    document = read_document(source, display_name(source))
    document = _with_bases(document, source.parent, (source.resolve(),))
    return _build(document, source, check_files=check_files, force_virtual=virtual)


def parse_config(
    text: str,
    *,
    source_name: str = "<string>",
    base_dir: Path | None = None,
    check_files: bool = True,
) -> Config:
    """Validate a configuration given as YAML text (e.g. from an MCAP log's metadata).

    :param text: the YAML.
    :param source_name: how messages name it; also gives ``{name}`` of ``log.path``.
    :param base_dir: directory relative paths are resolved against; default: the current one.
    :param check_files: check that referenced input files (``drives.eds``) exist.
    :raises ConfigError: any problem, in one line.
    """
    directory = Path.cwd() if base_dir is None else base_dir
    document = parse_document(text, Where(source_name, None, directory))
    document = _with_bases(document, directory, ())
    return _build(document, directory / source_name, check_files=check_files, force_virtual=False)


def _with_bases(document: Document, directory: Path, seen: tuple[Path, ...]) -> Document:
    """Resolve a top-level ``base:`` key: load the base (recursively) and overlay this file."""
    if not isinstance(document.value, dict) or "base" not in document.value:
        return document
    base = document.value["base"]
    if not isinstance(base, str) or not base:
        raise document.error("base", f"must be a file name, got {describe(base)}")
    base_path = directory / base
    resolved = base_path.resolve()
    if resolved in seen:
        raise document.error("base", f"circular base: {base!r} is already being loaded")
    shown = display_name(Path(document.origin.file).parent / base)
    if not base_path.is_file():
        raise document.error("base", f"no such file: {shown}")
    base_document = _with_bases(
        read_document(base_path, shown), base_path.parent, (*seen, resolved)
    )
    if not isinstance(base_document.value, dict):
        raise base_document.error(
            "", f"the top level must be a mapping, got {describe(base_document.value)}"
        )
    overlay = Document(
        value={k: v for k, v in document.value.items() if k != "base"},
        where={p: w for p, w in document.where.items() if p != "base"},
    )
    return merge_documents(base_document, overlay)


_TOP_KEYS = (
    "base",  # consumed by _with_bases; listed so that a typo of it gets a suggestion
    "bus",
    "loop",
    "robot",
    "joints",
    "controller",
    "trajectory",
    "scenario",
    "drives",
    "watchdogs",
    "rig",
    "log",
)


def _build(document: Document, source: Path, *, check_files: bool, force_virtual: bool) -> Config:
    top = Section(document, "", document.value, _TOP_KEYS)
    bus = _bus(top)
    if force_virtual:
        bus = dataclasses.replace(bus, interface=VIRTUAL_INTERFACE, options=MappingProxyType({}))
    loop = _loop(top)
    robot = _robot(top)
    joints = _joints(top)
    virtual = bus.interface == VIRTUAL_INTERFACE
    rig_section = top.raw("rig", None)
    if rig_section is not None and not isinstance(rig_section, Mapping):
        raise top.error("rig", f"must be a mapping, got {describe(rig_section)}")
    config = Config(
        bus=bus,
        loop=loop,
        robot=robot,
        joints=joints,
        controller=_controller(top),
        trajectory=_trajectory(top),
        scenario=_scenario(top, virtual),
        drives=_drives(top, check_files),
        watchdogs=_watchdogs(top),
        rig=None,
        rig_section=None if rig_section is None else MappingProxyType(dict(rig_section)),
        log=_log(top),
        source_path=source,
    )
    _check_bus(document, config)
    _check_workspace(document, config)
    if not virtual and rig_section is None:
        return config
    rig = _rig_spec(document, config)
    return dataclasses.replace(
        config, rig=rig, rig_section=_with_absolute_eds(config.rig_section, rig)
    )


def _check_bus(document: Document, config: Config) -> None:
    """The CiA 402 constraints across sections: 0x60C2 can express T; the bus load fits."""
    from drivers.cia402.busload import bus_load
    from drivers.cia402.settings import interpolation_period
    from drivers.errors import DriveConfigError

    try:
        interpolation_period(config.loop.period)
    except DriveConfigError:
        raise document.error(
            "loop.period",
            f"{config.loop.period} s cannot be written to 0x60C2 (1..255 x 10^-3..10^-6 s)",
        ) from None
    load = bus_load(
        len(config.joints),
        config.loop.period,
        config.bus.bitrate,
        tpdo2=config.drives.tpdo2,
        heartbeat_period_s=config.drives.heartbeat_period,
    )
    ceiling = config.drives.bus_load_ceiling
    if load.load > ceiling:
        raise document.error(
            "drives.bus_load_ceiling",
            f"worst-case bus load {load.load:.0%} is above the ceiling {ceiling:.0%} "
            f"({load.detail}): raise bus.bitrate or loop.period",
        )


def _bus(top: Section) -> BusConfig:
    s = top.sub("bus", ("interface", "channel", "bitrate", "options"))
    options = s.raw("options", {})
    if options is None:
        options = {}
    if not isinstance(options, Mapping):
        raise s.error(
            "options", f"must be a mapping of python-can arguments, got {describe(options)}"
        )
    for key, value in options.items():
        if key in ("interface", "channel", "bitrate", "bustype"):
            raise s.document.error(child_path(s.key_path("options"), key), f"set bus.{key} instead")
        if not (value is None or isinstance(value, str | int | float | bool)):
            raise s.document.error(
                child_path(s.key_path("options"), key), f"must be a scalar, got {describe(value)}"
            )
    return BusConfig(
        interface=s.string("interface"),
        channel=s.string("channel"),
        bitrate=s.integer("bitrate", 1_000_000, ge=1),
        options=MappingProxyType(dict(options)),
    )


def _loop(top: Section) -> LoopConfig:
    d = LoopConfig()
    s = top.sub("loop", [f.name for f in dataclasses.fields(LoopConfig)], default={})
    period = s.number("period", d.period, gt=0.0, le=1.0)
    return LoopConfig(
        period=period,
        sync=s.choice("sync", ("gateway", "kernel"), d.sync),
        feedback_deadline=s.number("feedback_deadline", d.feedback_deadline, gt=0.0, lt=period),
        sleep_margin=s.number("sleep_margin", d.sleep_margin, ge=0.0, lt=period),
        spin=s.boolean("spin", d.spin),
        priority=s.integer("priority", d.priority, ge=1, le=99, nullable=True),
        mlockall=s.boolean("mlockall", d.mlockall),
        cpu=s.integer("cpu", d.cpu, ge=0, nullable=True),
    )


def _robot(top: Section) -> RobotConfig:
    s = top.sub("robot", ("kinematics", *KINEMATICS))
    kind = s.choice("kinematics", KINEMATICS)
    for other in KINEMATICS:
        if other != kind and s.has(other):
            raise s.error(other, f"geometry of {other}, but robot.kinematics is {kind}")
    from psmc_hil import kinematics

    if kind == "five_bar":
        geometry = _dataclass_from(s, kind, kinematics.PAPER_FIVE_BAR)
    else:
        geometry = _serial_2link_params(s)
    return RobotConfig(kinematics=kind, geometry=geometry)


def _dataclass_from(parent: Section, key: str, default: Any) -> Any:
    """Read mapping ``key`` as overrides of the fields of the dataclass instance ``default``."""
    names = [f.name for f in dataclasses.fields(default)]
    s = parent.sub(key, names, default={})
    values = {name: _like(s, name, getattr(default, name)) for name in names if s.has(name)}
    try:
        return dataclasses.replace(default, **values)
    except (HilError, ValueError) as exc:
        raise parent.error(key, str(exc)) from None


def _like(s: Section, key: str, example: Any) -> Any:
    """Read ``key`` with the type of ``example`` (float, int, bool, str or a tuple of floats)."""
    if isinstance(example, bool):
        return s.boolean(key)
    if isinstance(example, int):
        return s.integer(key)
    if isinstance(example, float):
        return s.number(key)
    if isinstance(example, str):
        return s.string(key)
    if isinstance(example, tuple):
        items = s.items(key)
        if len(items) != len(example):
            raise s.error(key, f"must be a list of {len(example)} numbers, got {describe(items)}")
        return tuple(
            check_number(s.document, child_path(s.key_path(key), i), v) for i, v in enumerate(items)
        )
    raise s.error(key, f"cannot be set from the configuration (type {type(example).__name__})")


def _serial_2link_params(parent: Section) -> _Serial2LinkParams:
    s = parent.sub("serial_2link", ("l1", "l2", "elbow"))
    return _Serial2LinkParams(
        l1=s.number("l1", gt=0.0),
        l2=s.number("l2", gt=0.0),
        elbow=s.choice("elbow", ("up", "down"), "up"),
    )


@dataclass(frozen=True, kw_only=True)
class _Serial2LinkParams:
    """``robot.serial_2link``: link lengths l1, l2 (m) and the elbow branch."""

    l1: float
    l2: float
    elbow: str = "up"


_JOINT_KEYS = tuple(f.name for f in dataclasses.fields(JointConfig))


def _joints(top: Section) -> tuple[JointConfig, ...]:
    entries = top.items("joints", min_items=1)
    if len(entries) != DOF:
        raise top.error(
            "joints", f"the kinematics has {DOF} actuated joints, got {len(entries)} entries"
        )
    joints: list[JointConfig] = []
    names: dict[str, int] = {}
    nodes: dict[int, int] = {}
    for index, entry in enumerate(entries):
        s = Section(top.document, child_path("joints", index), entry, _JOINT_KEYS)
        sign = s.integer("sign", 1)
        if sign not in (1, -1):
            raise s.error("sign", f"must be 1 or -1, got {sign}")
        joint = JointConfig(
            name=s.string("name"),
            node_id=s.integer("node_id", ge=1, le=127),
            counts_per_rev=s.integer("counts_per_rev", ge=1),
            gear_ratio=s.number("gear_ratio", gt=0.0),
            sign=sign,
            offset=s.number("offset", 0.0),
            torque_limit=s.number("torque_limit", gt=0.0),
            efficiency=s.number("efficiency", 1.0, gt=0.0, le=1.0),
        )
        if joint.name in names:
            raise s.error(
                "name", f"duplicate joint name {joint.name!r} (also joints[{names[joint.name]}])"
            )
        if joint.node_id in nodes:
            raise s.error(
                "node_id",
                f"duplicate node id {joint.node_id} (also joints[{nodes[joint.node_id]}])",
            )
        names[joint.name] = index
        nodes[joint.node_id] = index
        joints.append(joint)
    return tuple(joints)


def _controller(top: Section) -> ControllerConfig:
    s = top.sub("controller", ("K", "B", "L", "H", "limits"))
    d = LimitsConfig()
    lim = s.sub("limits", ("force_norm", "joint_torque"), default={})
    return ControllerConfig(
        K=s.number("K", gt=0.0),
        B=s.number("B", ge=0.0),
        L=s.number("L", ge=0.0),
        H=s.number("H", ge=0.0),
        limits=LimitsConfig(
            force_norm=lim.number("force_norm", d.force_norm, gt=0.0, nullable=True),
            joint_torque=lim.boolean("joint_torque", d.joint_torque),
        ),
    )


_TRAJECTORY_KEYS = {
    "figure_eight": ("Ax", "Ay", "Lambda", "center"),
    "hold": ("point",),
    "step": ("before", "after", "t_step"),
}


def _trajectory(top: Section) -> TrajectoryConfig:
    every = sorted({k for keys in _TRAJECTORY_KEYS.values() for k in keys})
    kind = top.sub("trajectory", ("kind", *every)).choice("kind", tuple(_TRAJECTORY_KEYS))
    s = Section(
        top.document,
        "trajectory",
        top.raw("trajectory"),
        ("kind", *_TRAJECTORY_KEYS[kind]),
        unknown=f"not a parameter of kind {kind}",
    )
    if kind == "figure_eight":
        return FigureEightConfig(
            Ax=s.number("Ax", 0.25, ge=0.0),
            Ay=s.number("Ay", 0.15, ge=0.0),
            Lambda=s.number("Lambda", 6.0, gt=0.0),
            center=s.point("center") if s.has("center") else _paper_center(),
        )
    if kind == "hold":
        return HoldConfig(point=s.point("point"))
    return StepConfig(before=s.point("before"), after=s.point("after"), t_step=s.number("t_step"))


def _paper_center() -> tuple[float, float]:
    from psmc_hil import kinematics

    x, y = kinematics.PAPER_CENTER
    return (float(x), float(y))


def _scenario(top: Section, virtual: bool) -> ScenarioConfig:
    d = ScenarioConfig()
    s = top.sub("scenario", ("duration", "t0", "seed", "events"), default={})
    events: list[ScenarioEvent] = []
    for index, entry in enumerate(s.items("events", [])):
        path = child_path(s.key_path("events"), index)
        if not isinstance(entry, Mapping):
            raise s.document.error(path, f"must be a mapping with a kind, got {describe(entry)}")
        kinds = (*GATEWAY_EVENT_KINDS, *HARDWARE_EVENT_KINDS)
        kind = Section(s.document, path, entry, None).choice("kind", kinds)
        if kind == "jump":
            e = Section(s.document, path, entry, ("kind", "t", "offset"))
            events.append(JumpEvent(t=e.number("t"), offset=e.point("offset")))
            continue
        if not virtual:
            raise s.document.error(
                child_path(path, "kind"),
                f"{kind} events need the virtual rig "
                f"(bus.interface: {VIRTUAL_INTERFACE}, or --virtual)",
            )
        events.append(
            HardwareEvent(
                kind=kind, fields=MappingProxyType({k: v for k, v in entry.items() if k != "kind"})
            )
        )
    return ScenarioConfig(
        duration=s.number("duration", d.duration, gt=0.0),
        t0=s.number("t0", d.t0),
        seed=s.integer("seed", d.seed, ge=0),
        events=tuple(events),
    )


def _drives(top: Section, check_files: bool) -> DrivesConfig:
    d = DrivesConfig()
    s = top.sub("drives", [f.name for f in dataclasses.fields(DrivesConfig)], default={})
    eds_text = s.string("eds", None, nullable=True)
    eds = None
    if eds_text is not None:
        eds = _absolute(s.document.locate(s.key_path("eds")).directory / eds_text)
        if check_files and not eds.is_file():
            raise s.error("eds", f"no such file: {eds_text}")
    heartbeat = s.number("heartbeat_period", d.heartbeat_period, gt=0.0, le=65.535)
    if abs(heartbeat * 1e3 - round(heartbeat * 1e3)) > 1e-6:
        raise s.error(
            "heartbeat_period",
            f"must be a whole number of milliseconds (0x1017 is in ms), got {heartbeat}",
        )
    return DrivesConfig(
        eds=eds,
        tpdo2=s.boolean("tpdo2", d.tpdo2),
        heartbeat_period=heartbeat,
        heartbeat_timeout=s.number("heartbeat_timeout", d.heartbeat_timeout, gt=heartbeat),
        sdo_timeout=s.number("sdo_timeout", d.sdo_timeout, gt=0.0),
        bootup_timeout=s.number("bootup_timeout", d.bootup_timeout, gt=0.0),
        step_timeout=s.number("step_timeout", d.step_timeout, gt=0.0),
        on_fault=s.choice("on_fault", ("safe_stop", "reset"), d.on_fault),
        reset_retries=s.integer("reset_retries", d.reset_retries, ge=0),
        bus_load_ceiling=s.number("bus_load_ceiling", d.bus_load_ceiling, gt=0.0, le=1.0),
    )


def _watchdogs(top: Section) -> WatchdogsConfig:
    d = WatchdogsConfig()
    s = top.sub("watchdogs", [f.name for f in dataclasses.fields(WatchdogsConfig)], default={})
    return WatchdogsConfig(
        feedback_missing_cycles=s.integer(
            "feedback_missing_cycles", d.feedback_missing_cycles, ge=1
        ),
        max_motor_speed=s.number("max_motor_speed", d.max_motor_speed, gt=0.0),
        overrun_streak=s.integer("overrun_streak", d.overrun_streak, ge=1),
        singularity_min=s.number("singularity_min", d.singularity_min, ge=0.0, lt=1.0),
    )


def _log(top: Section) -> LogConfig:
    d = LogConfig()
    s = top.sub("log", ("path", "queue_size", "flush_interval"), default={})
    template = s.string("path", d.path)
    try:
        fields = [name for _, name, _, _ in string.Formatter().parse(template) if name is not None]
    except ValueError as exc:
        raise s.error("path", f"bad placeholder syntax: {exc}") from None
    for name in fields:
        if name not in LOG_PLACEHOLDERS:
            allowed = ", ".join("{" + p + "}" for p in LOG_PLACEHOLDERS)
            raise s.error("path", f"unknown placeholder {{{name}}}; allowed: {allowed}")
    directory = s.document.locate(s.key_path("path")).directory
    return LogConfig(
        path=str(_absolute(directory / template)),
        queue_size=s.integer("queue_size", d.queue_size, ge=1),
        flush_interval=s.number("flush_interval", d.flush_interval, gt=0.0, le=0.5),
    )


_WORKSPACE_STEP = 0.005
"""Spacing of the reference samples the workspace check looks at, s."""


def _check_workspace(document: Document, config: Config) -> None:
    """Every point of the reference (trajectory plus jumps) over the run must be reachable in
    the kinematics' working mode and at least ``watchdogs.singularity_min`` well conditioned:
    else the loop would trip a watchdog (or worse) on a pose it was told to reach.
    """
    from psmc_hil.errors import KinematicsError, ParameterError
    from psmc_hil.scenario import Jump, JumpingTrajectory

    try:
        trajectory = config.trajectory.build()
    except ParameterError as exc:
        raise document.error("trajectory", str(exc)) from None
    robot = config.robot.build_for_check()
    jumps = config.scenario.jumps
    reference = JumpingTrajectory(trajectory, [Jump(j.t, j.offset) for j in jumps])
    minimum = config.watchdogs.singularity_min
    checked: set[tuple[float, ...]] = set()
    for t in _sample_times(config):
        p = reference.position(t)
        if p in checked:  # at rest: the same point over and over
            continue
        checked.add(p)
        try:
            measure = robot.singularity(robot.inverse(p))
        except KinematicsError as exc:
            problem = f"unreachable ({exc})"
        else:
            if measure >= minimum:
                continue
            problem = f"singularity measure {measure:.3f} < watchdogs.singularity_min {minimum:g}"
        applied = [
            i for i, j in enumerate(config.scenario.events) if isinstance(j, JumpEvent) and j.t <= t
        ]
        where = child_path("scenario.events", applied[-1]) if applied else "trajectory"
        raise document.error(
            where,
            f"the reference leaves the {config.robot.kinematics} workspace at t = {t:.3f} s, "
            f"p = ({p[0]:.4f}, {p[1]:.4f}) m: {problem}",
        )


def _sample_times(config: Config) -> list[float]:
    """The experiment times the workspace check samples. Outside a figure-eight's motion
    (−Λ/8 … 9Λ/8) every reference is piecewise constant, changing only at a step or a jump:
    the run's ends, those instants, and the motion every 5 ms cover every point it takes.
    """
    start = config.scenario.t0
    end = start + config.scenario.duration
    times = {start, end}
    trajectory = config.trajectory
    if isinstance(trajectory, FigureEightConfig):
        lo = max(start, -trajectory.Lambda / 8.0)
        hi = min(end, 9.0 * trajectory.Lambda / 8.0)
        if hi > lo:
            steps = math.ceil((hi - lo) / _WORKSPACE_STEP)
            times.update(lo + (hi - lo) * k / steps for k in range(steps + 1))
    instants = [j.t for j in config.scenario.jumps]
    if isinstance(trajectory, StepConfig):
        instants.append(trajectory.t_step)
    times.update(t for t in instants if start <= t <= end)
    return sorted(times)


def _rig_spec(document: Document, config: Config) -> Any:
    """Validate the rig (``virtual_bus.spec``) on the resolved mapping; SpecError → ConfigError."""
    from virtual_bus.errors import SpecError, VirtualBusError
    from virtual_bus.spec import RigSpec

    if config.robot.kinematics != "five_bar":
        raise document.error(
            "robot.kinematics",
            f"the virtual rig simulates a five_bar only, got {config.robot.kinematics}",
        )
    directory = document.locate("rig").directory
    try:
        return RigSpec.from_config_mapping(_rig_mapping(config), base_dir=directory)
    except SpecError as exc:
        raise document.error(exc.path, exc.problem) from None
    except (VirtualBusError, HilError, ValueError) as exc:
        raise document.error("rig", str(exc)) from None


def _rig_mapping(config: Config) -> dict[str, Any]:
    """The resolved mapping the rig is read from. The simulated robot is the configured one:
    ``rig.plant.geometry`` defaults to ``robot.five_bar`` (set it to simulate a model mismatch).
    """
    mapping = config.to_mapping()
    rig = dict(mapping.get("rig") or {})
    plant = rig.get("plant") or {}
    if isinstance(plant, Mapping) and "geometry" not in plant:
        rig["plant"] = {**plant, "geometry": _plain(config.robot.geometry)}
    mapping["rig"] = rig
    return mapping


def _with_absolute_eds(section: Mapping[str, Any] | None, rig: Any) -> Mapping[str, Any] | None:
    """``rig.drives[i].eds`` made absolute (as the RigSpec resolved it), so the resolved YAML
    means the same file wherever it is read."""
    if section is None or not isinstance(section.get("drives"), list):
        return section
    drives = [
        {**entry, "eds": str(_absolute(rig.drives[i].eds))} if "eds" in entry else entry
        for i, entry in enumerate(section["drives"])
    ]
    return MappingProxyType({**section, "drives": drives})
