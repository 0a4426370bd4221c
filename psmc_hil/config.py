"""The gateway's configuration: YAML → the frozen dataclasses of :mod:`psmc_hil.config_model`,
validated on load.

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
import string
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

import can

from psmc_hil.config_model import (
    DOF,
    GATEWAY_EVENT_KINDS,
    HARDWARE_EVENT_KINDS,
    KINEMATICS,
    LOG_PLACEHOLDERS,
    VIRTUAL_INTERFACE,
    VIRTUAL_RIG_CHANNEL,
    BusConfig,
    Config,
    ControllerConfig,
    DrivesConfig,
    FigureEightConfig,
    HardwareEvent,
    HoldConfig,
    JointConfig,
    JumpEvent,
    LimitsConfig,
    LogConfig,
    LoopConfig,
    RobotConfig,
    ScenarioConfig,
    ScenarioEvent,
    StepConfig,
    TrajectoryConfig,
    WatchdogsConfig,
    absolute_path,
    is_virtual_rig_bus,
    to_plain,
)
from psmc_hil.config_ranges import check_ranges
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
from psmc_hil.rig_seam import RigSpec, problem_location, virtual_rig

# --------------------------------------------------------------------------- loading


def load_config(path: Path | str, *, check_files: bool = True, virtual: bool = False) -> Config:
    """Read and validate a configuration file.

    :param path: the YAML file; it is named as given in error messages.
    :param check_files: check that referenced input files (``drives.eds``) exist.
    :param virtual: validate it for a run on the virtual rig (``--virtual``): ``bus.interface``
        becomes ``virtual_bus`` (channel kept unless it is a broker's socket, then
        ``rig0``; ``bus.options`` dropped), so the rig
        specification is built and the rig's scenario events are allowed.
    :raises ConfigError: any problem, in one line: file, line, key path, problem.
    """
    source = Path(path)
    document = read_document(source, display_name(source))
    document = _with_bases(document, source.parent, (source.resolve(),))
    return build_config(document, source, check_files=check_files, force_virtual=virtual)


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
    return build_config(
        document, directory / source_name, check_files=check_files, force_virtual=False
    )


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
    if not base_path.exists():  # anything else but a regular file: read_document says why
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


def build_config(
    document: Document, source: Path, *, check_files: bool, force_virtual: bool
) -> Config:
    """The validated :class:`Config` of a parsed document (bases merged).

    :param source: the file it came from (names it in messages, gives ``{name}``).
    :param check_files: check that referenced input files (``drives.eds``) exist.
    :param force_virtual: run it on the virtual rig (``--virtual``).
    :raises ConfigError: any problem, in one line.
    """
    top = Section(document, "", document.value, _TOP_KEYS)
    bus = _bus(top)
    if force_virtual:
        broker = virtual_rig().is_broker_channel(bus.channel)
        channel = VIRTUAL_RIG_CHANNEL if broker else bus.channel
        bus = dataclasses.replace(
            bus, interface=VIRTUAL_INTERFACE, channel=channel, options=MappingProxyType({})
        )
    loop = _loop(top)
    robot = _robot(top)
    joints = _joints(top)
    virtual = is_virtual_rig_bus(bus)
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
    check_ranges(document)  # the readers' own bounds first; the ranges before any arithmetic
    _check_bus(document, config)
    _check_workspace(document, config)
    if virtual or rig_section is not None:
        rig = _rig_spec(document, config)
        config = dataclasses.replace(
            config, rig=rig, rig_section=_with_absolute_eds(config.rig_section, rig)
        )
    return _with_plausibility(document, config, check_files)


def _with_plausibility(document: Document, config: Config, check_files: bool) -> Config:
    """``config`` with the warnings of :func:`psmc_hil.plausibility.check_plausibility`."""
    from psmc_hil.plausibility import check_plausibility, eds_facts_reader

    facts_of = eds_facts_reader(()) if check_files else (lambda path: None)
    warnings = check_plausibility(document, config, facts_of, virtual=config.is_virtual)
    return dataclasses.replace(config, warnings=warnings)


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
    host = config.drives.host_node_id
    if host in {joint.node_id for joint in config.joints}:
        raise document.error(
            "drives.host_node_id", f"{host} is also a joint's node_id: the host needs its own"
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
                f"(bus.interface: {VIRTUAL_INTERFACE} on an in-process channel, or --virtual)",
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
        eds = absolute_path(s.document.locate(s.key_path("eds")).directory / eds_text)
        if check_files:
            _check_eds(s, eds_text, eds)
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
        **_drive_protection(s, d),
    )


def _check_eds(s: Section, shown: str, eds: Path) -> None:
    """``drives.eds`` must be an EDS describing the objects the driver uses."""
    from drivers.cia402.dictionary import builtin_dictionary
    from psmc_hil.eds_file import EdsError, read_eds

    if not eds.exists():
        raise s.error("eds", f"no such file: {shown}")
    try:
        read_eds(eds, sorted(builtin_dictionary().indices))
    except EdsError as exc:
        raise s.error("eds", f"{shown}: {exc}") from None


def _whole_ms(s: Section, key: str, value: float) -> float:
    if abs(value * 1e3 - round(value * 1e3)) > 1e-6:
        raise s.error(key, f"must be a whole number of milliseconds, got {value}")
    return value


def _drive_protection(s: Section, d: DrivesConfig) -> dict[str, Any]:
    """The drive-side protection keys of ``drives:`` (DESIGN.md "Drive-side protection")."""
    period = _whole_ms(
        s,
        "host_heartbeat_period",
        s.number("host_heartbeat_period", d.host_heartbeat_period, ge=0.001, le=65.535),
    )
    consumer = s.number("consumer_heartbeat_time", None, nullable=True, gt=period, le=65.535)
    return {
        "host_node_id": s.integer("host_node_id", d.host_node_id, ge=1, le=127),
        "host_heartbeat_period": period,
        "consumer_heartbeat_time": (
            None if consumer is None else _whole_ms(s, "consumer_heartbeat_time", consumer)
        ),
        "abort_connection_option": s.integer(
            "abort_connection_option", d.abort_connection_option, ge=-32768, le=32767
        ),
        "allow_unprotected": s.boolean("allow_unprotected", d.allow_unprotected),
        "safe_stop_timeout": s.number("safe_stop_timeout", d.safe_stop_timeout, gt=0.0, le=60.0),
        "safe_stop_sdo_timeout": s.number(
            "safe_stop_sdo_timeout", d.safe_stop_sdo_timeout, gt=0.0, le=10.0
        ),
    }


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
    # Written: relative to its file. Left out: ./runs/ of the directory the run starts in.
    directory = s.document.locate(s.key_path("path")).directory if s.has("path") else Path.cwd()
    return LogConfig(
        path=str(absolute_path(directory / template)),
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


def _rig_spec(document: Document, config: Config) -> RigSpec:
    """Validate the rig (:mod:`psmc_hil.rig_seam`) on the resolved mapping; its errors located
    at their key."""
    if config.robot.kinematics != "five_bar":
        raise document.error(
            "robot.kinematics",
            f"the virtual rig simulates a five_bar only, got {config.robot.kinematics}",
        )
    directory = document.locate("rig").directory
    try:
        return virtual_rig().read_spec(_rig_mapping(config), base_dir=directory)
    except (can.CanError, HilError, ValueError) as exc:
        located = problem_location(exc)
        raise document.error(*(located or ("rig", str(exc)))) from None


def _rig_mapping(config: Config) -> dict[str, Any]:
    """The resolved mapping the rig is read from. The simulated robot is the configured one:
    ``rig.plant.geometry`` defaults to ``robot.five_bar`` (set it to simulate a model mismatch).
    """
    mapping = config.to_mapping()
    rig = dict(mapping.get("rig") or {})
    plant = rig.get("plant") or {}
    if isinstance(plant, Mapping) and "geometry" not in plant:
        rig["plant"] = {**plant, "geometry": to_plain(config.robot.geometry)}
    mapping["rig"] = rig
    return mapping


def _with_absolute_eds(
    section: Mapping[str, Any] | None, rig: RigSpec
) -> Mapping[str, Any] | None:
    """``rig.drives[i].eds`` made absolute (as the RigSpec resolved it), so the resolved YAML
    means the same file wherever it is read."""
    if section is None or not isinstance(section.get("drives"), list):
        return section
    drives = [
        {**entry, "eds": str(absolute_path(rig.drives[i].eds))} if "eds" in entry else entry
        for i, entry in enumerate(section["drives"])
    ]
    return MappingProxyType({**section, "drives": drives})
