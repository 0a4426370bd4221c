"""One gateway run: assemble bus, drives, law and logger; bring up; loop; stop safely.

The imperative shell around the pure core. Three ways to run (DESIGN.md):

- lockstep on the in-process virtual rig (``--virtual``): simulated clock, deterministic;
- real time on the virtual rig (``--virtual --realtime``): broker + drives in child processes;
- real time on the configured python-can interface (hardware).

Exit codes: 0 done (or stopped by SIGINT/SIGTERM), 3 safe stop (a watchdog or a failed
bring-up; one line on stderr says which and when). Configuration errors (2) never get here.
"""

from __future__ import annotations

import collections
import contextlib
import gc
import signal
import socket
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from types import FrameType
from typing import Any

import can

from psmc_hil import __version__, native
from psmc_hil.clock import Clock, RealTimeClock, SimulatedClock
from psmc_hil.config_model import Config
from psmc_hil.control import Psmc
from psmc_hil.errors import BusOpenError, HilError
from psmc_hil.log.records import CycleRecord
from psmc_hil.log.schemas import LogLevel
from psmc_hil.log.tap import TappedBus
from psmc_hil.log.writer import LogStats, McapLogger
from psmc_hil.log_target import log_target
from psmc_hil.loop import ControlLoop, LoopResult, LoopSettings
from psmc_hil.options import RunOptions
from psmc_hil.rtos import apply_realtime, set_timer_slack
from psmc_hil.scenario import Jump, JumpingTrajectory
from psmc_hil.sdo_abort_keys import explain_bringup_error
from psmc_hil.timing import LoopTiming
from psmc_hil.watchdogs import WatchdogLimits, Watchdogs

EXIT_OK = 0
EXIT_SAFE_STOP = 3
_EVENT_SOURCE = "gateway"
#: Simulated time the lockstep rig runs on after the gateway's shutdown, ns.
_SETTLE_AFTER_NS = 200_000_000
#: Event lines held back for stderr while the loop runs (the log keeps them all).
_HELD_LINES = 200
#: GIL switch interval while the real-time loop runs, s.
_SWITCH_INTERVAL_S = 2e-4


def build_trajectory(config: Config) -> JumpingTrajectory:
    """The configured trajectory with the scenario's jumps of the commanded position."""
    jumps = [Jump(j.t, tuple(j.offset)) for j in config.scenario.jumps]
    return JumpingTrajectory(config.trajectory.build(), jumps)


def drive_settings(config: Config) -> Any:
    """``drivers.cia402.DriveSettings`` from the ``drives:``, ``loop:`` and ``bus:`` sections."""
    from drivers.cia402.settings import DriveSettings

    d = config.drives
    return DriveSettings(
        period_s=config.loop.period,
        eds_path=str(d.eds) if d.eds is not None else None,
        tpdo2=d.tpdo2,
        heartbeat_period_s=d.heartbeat_period,
        heartbeat_timeout_s=d.heartbeat_timeout,
        sdo_timeout_s=d.sdo_timeout,
        bootup_timeout_s=d.bootup_timeout,
        step_timeout_s=d.step_timeout,
        on_fault="reset" if d.on_fault == "reset" else "safe_stop",
        reset_retries=d.reset_retries,
        bus_load_ceiling=d.bus_load_ceiling,
        bitrate=config.bus.bitrate,
        safe_stop_timeout_s=d.safe_stop_timeout,
        host_node_id=d.host_node_id,
        host_heartbeat_period_s=d.host_heartbeat_period,
        consumer_heartbeat_s=d.consumer_heartbeat,
        abort_connection_option=d.abort_connection_option,
        allow_unprotected=d.allow_unprotected,
    )


def joint_configs(config: Config) -> list[Any]:
    """``drivers.cia402.JointConfig`` per joint."""
    from drivers.cia402.settings import JointConfig

    return [
        JointConfig(
            name=j.name,
            node_id=j.node_id,
            counts_per_rev=j.counts_per_rev,
            gear_ratio=j.gear_ratio,
            sign=j.sign,
            offset=j.offset,
            torque_limit=j.torque_limit,
            efficiency=j.efficiency,
        )
        for j in config.joints
    ]


class _Events:
    """The drivers' and the gateway's event sink: stamps, logs, and echoes to stderr.

    Inside the loop the echo is held back (the sink must not block the cycle on a slow
    terminal) and printed when the loop is done; the log gets every event at once.
    """

    def __init__(self, logger: McapLogger, now_ns: Callable[[], int], verbose: bool) -> None:
        self._logger = logger
        self._now_ns = now_ns
        self._verbose = verbose
        self._held: collections.deque[str] | None = None
        self._held_dropped = 0

    def event(self, level: int, name: str, text: str) -> None:
        self._logger.event(level, name, text, self._now_ns())
        if level >= LogLevel.WARN or self._verbose:
            line = f"psmc-hil: {LogLevel(level).name.lower()}: {name}: {text}"
            if self._held is None:
                print(line, file=sys.stderr)
            elif len(self._held) < _HELD_LINES:
                self._held.append(line)
            else:
                self._held_dropped += 1

    @contextlib.contextmanager
    def held_echo(self) -> Iterator[None]:
        """Hold the stderr echo back while the loop runs; print it afterwards."""
        self._held = collections.deque()
        try:
            yield
        finally:
            held, self._held = self._held, None
            for line in held:
                print(line, file=sys.stderr)
            if self._held_dropped:
                print(
                    f"psmc-hil: {self._held_dropped} more events in the log", file=sys.stderr
                )
                self._held_dropped = 0


@dataclass
class _Stop:
    """Set by SIGINT/SIGTERM; the loop checks it once per cycle."""

    signum: int | None = None

    def __call__(self) -> bool:
        return self.signum is not None


@contextlib.contextmanager
def _signals(stop: _Stop) -> Iterator[None]:
    def on_signal(signum: int, _frame: FrameType | None) -> None:
        stop.signum = signum

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


@contextlib.contextmanager
def _no_gc() -> Iterator[None]:
    """No collector pause inside the loop: freeze what bring-up built, collect afterwards."""
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        yield
    finally:
        gc.enable()
        gc.unfreeze()
        gc.collect()


@contextlib.contextmanager
def _prompt_wakeups(realtime: bool) -> Iterator[None]:
    """In real time, wake the loop thread promptly: it must not wait the interpreter's default
    5 ms for the GIL while the log writer thread runs (switch every 200 µs), nor the kernel's
    default 50 µs timer slack on each sleep (1 ns)."""
    if not realtime:
        yield
        return
    previous = sys.getswitchinterval()
    sys.setswitchinterval(_SWITCH_INTERVAL_S)
    slack = set_timer_slack(1)
    try:
        yield
    finally:
        sys.setswitchinterval(previous)
        if slack is not None:
            set_timer_slack(slack)


class _Progress:
    """``t = 3.2 s of -1.0 … 8.0 s`` (experiment time, as in the log) on a terminal, in place."""

    def __init__(self, t0: float, duration: float) -> None:
        self._t0 = t0
        self._duration = duration

    def __call__(self, fraction: float) -> None:
        t, end = self._t0 + fraction * self._duration, self._t0 + self._duration
        sys.stdout.write(f"\r  t = {t:5.1f} s of {self._t0:.1f} … {end:.1f} s")
        sys.stdout.flush()

    def done(self) -> None:
        sys.stdout.write("\n")


@dataclass
class _Rig:
    """What the chosen mode provides: the bus, the clock and how to tear it down."""

    bus: can.BusABC
    clock: Clock
    stamp_offset_ns: int
    medium: Any = None
    rig: Any = None
    close: Callable[[], None] = lambda: None


def _lockstep_rig(config: Config, start: tuple[float, float]) -> _Rig:
    from virtual_bus.bus import VirtualBus
    from virtual_bus.rig import Rig, create_medium

    medium = create_medium(
        config.rig, seed=config.scenario.seed, name=config.bus.channel, bitrate=config.bus.bitrate
    )
    rig = Rig.build(medium, config.rig, start=start)
    bus = VirtualBus(channel=config.bus.channel, medium=medium)

    def close() -> None:
        # On a real bus time goes on after the gateway lets go; give the simulated drives the
        # same: their own watchdogs act on what the shutdown could not reach (a silent node).
        medium.advance_to(medium.now_ns() + _SETTLE_AFTER_NS)
        rig.close()
        medium.close()

    return _Rig(bus, SimulatedClock(medium), 0, medium, rig, close)


def _realtime_clock(config: Config) -> RealTimeClock:
    return RealTimeClock(
        margin_ns=round(config.loop.sleep_margin * 1e9), spin=config.loop.spin
    )


def _realtime_virtual_rig(config: Config, start: tuple[float, float]) -> _Rig:
    from psmc_hil.virtual_rig import RealtimeRig

    processes = RealtimeRig(config.resolved_yaml(), [j.node_id for j in config.joints], start)
    bus: can.BusABC | None = None
    try:
        processes.start_broker()
        # One line, so python-can tools (can.logger, can.viewer) can attach to the live run.
        print(f"psmc-hil: virtual bus broker: {processes.socket} "
              f"(python -m can.logger -i virtual_bus -c {processes.socket})", flush=True)
        bus = can.Bus(interface="virtual_bus", channel=processes.socket)
        processes.start_drives(bus)
    except BaseException:
        if bus is not None:
            bus.shutdown()
        processes.stop()
        raise
    opened = bus
    clock = _realtime_clock(config)

    def close() -> None:
        opened.shutdown()
        processes.stop()

    return _Rig(opened, clock, time.time_ns() - clock.now_ns(), close=close)


def _hardware_rig(config: Config) -> _Rig:
    b = config.bus
    try:
        bus = can.Bus(interface=b.interface, channel=b.channel, bitrate=b.bitrate, **b.options)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        raise BusOpenError(f"cannot open CAN bus {b.interface}:{b.channel}: {exc}") from None
    clock = _realtime_clock(config)
    return _Rig(bus, clock, time.time_ns() - clock.now_ns(), close=bus.shutdown)


def _run_metadata(config: Config, options: RunOptions, clock: Clock, started: datetime) -> dict:
    mode = "lockstep" if clock.kind == "simulated" else "realtime"
    return {
        "version": __version__,
        "start_time": started.isoformat(),
        "clock": clock.kind,
        "mode": f"{'virtual' if options.virtual or config.is_virtual else 'hardware'}-{mode}",
        "interface": config.bus.interface,
        "channel": config.bus.channel,
        "seed": str(config.scenario.seed),
        "duration": repr(config.scenario.duration),
        "config_file": str(config.source_path),
        "host": socket.gethostname(),
        "python_can": can.__version__,
        "native": "compiled" if native.COMPILED else f"source ({native.WHY_INTERPRETED})",
    }


def _timing_lines(timing: LoopTiming) -> list[str]:
    lines = [f"{name}: {s.describe()}" for name, s in timing.summaries().items()]
    lines.append(f"loop.missed_deadlines: {timing.missed_deadlines}")
    return lines


def run_gateway(config: Config, options: RunOptions) -> int:
    """Run the configured experiment once; see the module docstring for the exit codes.

    :raises HilError: the bus (:class:`BusOpenError`) or the rig cannot be opened, the log
        cannot be created (nothing has moved yet; the CLI prints the line).
    """
    from drivers.cia402.group import DriveGroup
    from drivers.errors import DriveError

    started = datetime.now(UTC)
    out = log_target(config, started, options.out, force=options.force)
    out.parent.mkdir(parents=True, exist_ok=True)
    kinematics = config.robot.build_for_check()
    trajectory = build_trajectory(config)
    law = config.build_law()
    lockstep = config.is_virtual and not options.realtime
    first = trajectory.position(config.scenario.t0)
    start = (first[0], first[1])
    if lockstep:
        rig = _lockstep_rig(config, start)
    elif config.is_virtual:
        rig = _realtime_virtual_rig(config, start)
    else:
        rig = _hardware_rig(config)
    clock = rig.clock
    offset = rig.stamp_offset_ns

    def stamp() -> int:
        return clock.now_ns() + offset

    try:
        logger = McapLogger(
            out,
            n=2,
            m=len(config.joints),
            channel_name=config.bus.channel,
            mode="lockstep" if lockstep else "realtime",
            queue_size=config.log.queue_size,
            flush_interval_s=config.log.flush_interval,
            # lockstep: log times from the real start (the data keep the simulated stamps)
            log_time_offset_ns=round(started.timestamp() * 1e6) * 1000 if lockstep else 0,
            metadata={
                "psmc_hil.config": {"yaml": config.resolved_yaml()},
                "psmc_hil.run": _run_metadata(config, options, clock, started),
            },
        )
    except HilError:
        rig.close()
        raise
    print(f"psmc-hil: logging to {out}")
    events = _Events(logger, stamp, verbose=options.progress)
    bus = TappedBus(rig.bus, logger, stamp, rx_stamp="frame" if lockstep else "now")
    code = EXIT_SAFE_STOP
    result: LoopResult | None = None
    group: Any = None
    try:
        group = DriveGroup(bus, joint_configs(config), drive_settings(config), events, clock)
        events.event(
            LogLevel.INFO, _EVENT_SOURCE, f"bus load of the configuration: {group.bus_load}"
        )
        group.bring_up()
        print(f"psmc-hil: drive-side protection: {group.protection_line()}")
        logger.add_metadata("psmc_hil.drives", _drive_metadata(group.constants()))
        if not lockstep:
            for ok, message in apply_realtime(
                config.loop.priority, config.loop.mlockall, config.loop.cpu
            ):
                events.event(LogLevel.INFO if ok else LogLevel.WARN, "realtime", message)
        with events.held_echo():
            result = _loop(config, options, rig, bus, group, kinematics, trajectory, law, logger)
        code = _finish(result, group, events, config.scenario.t0)
    except DriveError as exc:
        reason = explain_bringup_error(exc, config)
        events.event(LogLevel.FATAL, _EVENT_SOURCE, f"bring-up failed: {reason}")
        print(f"psmc-hil: safe stop: bring-up failed: {reason}", file=sys.stderr)
        code = EXIT_SAFE_STOP
    finally:
        if group is not None:
            group.shutdown()
        stats = logger.close()
        bus.shutdown()
        rig.close()
    if logger.failed and code == EXIT_OK:  # never exit 0 with a log that lost data
        code = EXIT_SAFE_STOP
        print(
            f"psmc-hil: log_failed: the log lost data it was given: {'; '.join(stats.errors)}",
            file=sys.stderr,
        )
    _report(out, result, stats, rig)
    if group is not None:  # the run's last lines: what the stop confirmed, per node
        what = "safe stop" if code else "shutdown"
        for outcome in group.stop_outcomes:
            print(f"psmc-hil: {what}: {outcome.text}", file=sys.stderr)
    return code


def _drive_metadata(constants: list[dict[str, Any]]) -> dict[str, str]:
    flat: dict[str, str] = {}
    for node in constants:
        prefix = f"node{node['node_id']}"
        for key, value in node.items():
            if key != "node_id":
                flat[f"{prefix}.{key}"] = str(value)
    return flat


def _loop(
    config: Config,
    options: RunOptions,
    rig: _Rig,
    bus: can.BusABC,
    group: Any,
    kinematics: Any,
    trajectory: JumpingTrajectory,
    law: Psmc,
    logger: McapLogger,
) -> LoopResult:
    period_ns = round(config.loop.period * 1e9)
    cycles = round(config.scenario.duration / config.loop.period)
    clock = rig.clock
    limits = WatchdogLimits(
        feedback_missing_cycles=config.watchdogs.feedback_missing_cycles,
        max_joint_step=tuple(group.encoder_jump_limit(config.watchdogs.max_motor_speed)),
        overrun_streak=config.watchdogs.overrun_streak,
        singularity_min=config.watchdogs.singularity_min,
    )
    kernel_sync = config.loop.sync == "kernel"
    t_start = (clock.now_ns() // period_ns + 1) * period_ns
    if kernel_sync:
        # The SYNC task starts one period before the first cycle, on a period boundary still
        # to come: it sends at its start, so its SYNCs keep that phase (not bring-up's end).
        t_start += period_ns
    if rig.rig is not None:
        # Scenario windows (power cut, contact, faults) are in experiment time: 0 is t0 away.
        rig.rig.start_scenario(t_start - round(config.scenario.t0 * 1e9))
    settings = LoopSettings(
        period_ns=period_ns,
        feedback_deadline_ns=round(config.loop.feedback_deadline * 1e9),
        t0=config.scenario.t0,
        cycles=cycles,
        produce_sync=not kernel_sync,
        t_start_ns=t_start,
        stamp_offset_ns=rig.stamp_offset_ns,
        spin_feedback=isinstance(clock, RealTimeClock) and config.loop.spin,
    )
    stop = _Stop()
    progress = (
        _Progress(config.scenario.t0, config.scenario.duration) if options.progress else None
    )
    loop = ControlLoop(
        settings,
        clock,
        bus,
        group,
        kinematics,
        trajectory,
        law,
        Watchdogs(limits),
        logger,
        [j.name for j in config.joints],
        CycleRecord(2, len(config.joints)),
        stop,
        progress,
    )
    with _signals(stop), _no_gc(), _prompt_wakeups(clock.kind == "realtime"):
        if kernel_sync:
            clock.sleep_until(t_start - period_ns)
            group.start_kernel_sync(config.loop.period)
        result = loop.run()
    if progress is not None:
        progress.done()
    return result


def _finish(result: LoopResult, group: Any, events: _Events, t0: float) -> int:
    if result.trip is not None:
        # First: with a kernel SYNC the drives still run. The time the drivers' event names
        # is the trip's in experiment time, as on every other line of the run.
        group.safe_stop(round(t0 * 1e9) + result.trip.t_ns - result.t_start_ns)
    for line in _timing_lines(result.timing):
        events.event(LogLevel.INFO, "timing", line)
    counters = ", ".join(f"{name} {count}" for name, count in group.counters.items())
    events.event(LogLevel.INFO, "cia402.group", f"counters: {counters}")
    if result.trip is not None:
        line = result.trip.line(result.t_start_ns, t0)
        events.event(LogLevel.FATAL, f"watchdog.{result.trip.name}", line)
        print(f"psmc-hil: {line}", file=sys.stderr)
        return EXIT_SAFE_STOP
    if result.interrupted:
        events.event(LogLevel.INFO, _EVENT_SOURCE, "stopped by signal: orderly shutdown")
    return EXIT_OK


def _report(out: Path, result: LoopResult | None, stats: LogStats, rig: _Rig) -> None:
    """The end-of-run summary on stdout, computed from the log just written."""
    from psmc_hil.run_summary import print_run_summary

    print_run_summary(out, result, stats, rig.medium)
