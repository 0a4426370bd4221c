"""The gateway's configuration as data: frozen dataclasses, one per section of the YAML file.

Built and validated by :mod:`psmc_hil.config` (:func:`~psmc_hil.config.load_config`); every key,
its unit and default is documented in ``docs/configuration.md``. :class:`Config` turns itself
back into YAML (:meth:`Config.resolved_yaml`) and builds the control law of its section
(:meth:`Config.build_law`, eq. 29–31).
"""

from __future__ import annotations

import dataclasses
import os.path
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, ClassVar

import yaml

from psmc_hil.config_schema import Document, Where, display_name
from psmc_hil.overrides import apply_overrides
from psmc_hil.rig_seam import RigSpec, virtual_rig

if TYPE_CHECKING:  # the core is imported when a law is built
    from psmc_hil.control import Psmc

VIRTUAL_INTERFACE = "virtual_bus"
"""The python-can interface name of the virtual rig's bus."""

VIRTUAL_RIG_CHANNEL = "rig0"
"""The medium name ``--virtual`` gives a configuration whose channel is a broker's socket."""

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


def is_virtual_rig_bus(bus: BusConfig) -> bool:
    """``virtual_bus`` on an in-process medium: the project's own rig. ``virtual_bus`` on a
    broker's socket (a channel with ``/`` or ending in ``.sock``) is a bus like any other: the
    gateway runs in real time against whatever is attached to that broker."""
    return bus.interface == VIRTUAL_INTERFACE and not virtual_rig().is_broker_channel(bus.channel)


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
    :param host_node_id: the gateway's own node id; its heartbeat is 0x700 + this id.
    :param host_heartbeat_period: period of the gateway's heartbeat, s (whole ms).
    :param consumer_heartbeat_time: 0x1016 on every drive: the host heartbeat may be missing
        this long before the drive reacts, s (whole ms); ``None``: 3 × the host period.
    :param abort_connection_option: 0x6007 on every drive (the reaction to a lost host:
        1 fault, 2 disable voltage, 3 quick stop; see the drive's manual).
    :param allow_unprotected: run with a drive that refuses 0x1016 or 0x6007.
    :param safe_stop_timeout: bound of the whole safe stop, bus-off waits included, s.
    :param safe_stop_sdo_timeout: wait for one SDO reply during the safe stop, s.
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
    host_node_id: int = 127
    host_heartbeat_period: float = 0.1
    consumer_heartbeat_time: float | None = None
    abort_connection_option: int = 3
    allow_unprotected: bool = False
    safe_stop_timeout: float = 2.0
    safe_stop_sdo_timeout: float = 0.05

    @property
    def consumer_heartbeat(self) -> float:
        """0x1016's consumer time, s: the configured one, else 3 × the host period."""
        if self.consumer_heartbeat_time is not None:
            return self.consumer_heartbeat_time
        return 3 * self.host_heartbeat_period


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

    :param path: output file template (absolute) with ``{time}`` / ``{name}`` placeholders;
        left out: ``runs/{name}-{time}.mcap`` under the current directory.
    :param queue_size: entries of the bounded queue between the loop and the writer.
    :param flush_interval: longest time between chunk flushes, s.
    """

    path: str = "runs/{name}-{time}.mcap"
    queue_size: int = 65536
    flush_interval: float = 0.25


# --------------------------------------------------------------------------- the whole


@dataclass(frozen=True, kw_only=True)
class Config:
    """A validated configuration. Build it with :func:`load_config` or :func:`parse_config`.

    :param rig: the virtual rig's spec (:mod:`psmc_hil.rig_seam`); ``None`` when the file
        has no ``rig:`` section and ``bus.interface`` is not ``virtual_bus``.
    :param rig_section: the ``rig:`` mapping as written (for :meth:`resolved_yaml`), or ``None``.
    :param source_path: the file it was loaded from (not compared: two files configuring the
        same run compare equal).
    :param warnings: what the plausibility check found implausible but possible, one located
        line each (``psmc_hil.plausibility``; not compared, not in the resolved YAML).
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
    rig: RigSpec | None = None
    rig_section: Mapping[str, Any] | None = field(default=None, repr=False)
    log: LogConfig
    source_path: Path = field(compare=False)
    warnings: tuple[str, ...] = field(default=(), compare=False, repr=False)

    @property
    def is_virtual(self) -> bool:
        """Whether the configured bus is the virtual rig's (:func:`is_virtual_rig_bus`)."""
        return is_virtual_rig_bus(self.bus)

    def to_mapping(self) -> dict[str, Any]:
        """The resolved configuration as plain YAML values (every default filled in)."""
        mapping: dict[str, Any] = {
            "bus": to_plain(self.bus),
            "loop": to_plain(self.loop),
            "robot": {
                "kinematics": self.robot.kinematics,
                self.robot.kinematics: to_plain(self.robot.geometry),
            },
            "joints": [to_plain(j) for j in self.joints],
            "controller": to_plain(self.controller),
            "trajectory": {"kind": self.trajectory.kind, **to_plain(self.trajectory)},
            "scenario": {
                **to_plain(self.scenario),
                "events": [_event_mapping(e) for e in self.scenario.events],
            },
            "drives": to_plain(self.drives),
            "watchdogs": to_plain(self.watchdogs),
        }
        if self.rig_section is not None:
            mapping["rig"] = to_plain(self.rig_section)
        mapping["log"] = to_plain(self.log)
        return mapping

    def resolved_yaml(self) -> str:
        """The resolved configuration as YAML; :func:`parse_config` of it gives an equal Config."""
        return yaml.safe_dump(
            self.to_mapping(), sort_keys=False, allow_unicode=True, default_flow_style=None
        )

    def build_law(self, n: int = 2) -> Psmc:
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
        settings: Iterable[tuple[str, Any]] = (),
    ) -> Config:
        """A copy with command-line overrides applied and validated like the file.

        :param duration: ``scenario.duration``, s.
        :param seed: ``scenario.seed``.
        :param log_path: ``log.path`` (relative: to the current directory; placeholders allowed).
        :param settings: ``--set`` overrides, (dotted key, value), applied first
            (:mod:`psmc_hil.overrides`).
        :raises ConfigError: an override is out of range, or names no key of the configuration.
        """
        mapping = self.to_mapping()
        origin = Where(
            f"{display_name(self.source_path)} (with overrides)", None, self.source_path.parent
        )
        apply_overrides(mapping, settings, origin)
        if duration is not None:
            mapping["scenario"]["duration"] = duration
        if seed is not None:
            mapping["scenario"]["seed"] = seed
        if log_path is not None:
            mapping["log"]["path"] = str(absolute_path(Path(log_path)))
        document = Document(value=mapping, where={"": origin})
        from psmc_hil.config import build_config  # the loader imports this module

        return build_config(document, self.source_path, check_files=True, force_virtual=False)


def absolute_path(path: Path) -> Path:
    """``path`` made absolute (against the current directory) with ``..`` folded, links kept."""
    return Path(os.path.normpath(path.absolute()))


def to_plain(value: Any) -> Any:
    """Dataclasses, tuples, paths and mappings → plain YAML values."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: to_plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        return {str(k): to_plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_plain(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value


def _event_mapping(event: ScenarioEvent) -> dict[str, Any]:
    if isinstance(event, JumpEvent):
        return {"kind": event.kind, "t": event.t, "offset": list(event.offset)}
    return {"kind": event.kind, **to_plain(event.fields)}
