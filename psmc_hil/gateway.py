"""One gateway run: assemble bus, drives, law and logger; bring up; loop; stop safely.

The imperative shell around the pure core. Three ways to run (DESIGN.md):

- lockstep on the in-process virtual rig (``--virtual``): simulated clock, deterministic;
- real time on the virtual rig (``--virtual --realtime``): broker + drives in child processes;
- real time on the configured python-can interface (hardware).

Exit codes: 0 done (or stopped on request: SIGINT/SIGTERM in the CLI), 1 done but the log lost
messages (:mod:`psmc_hil.log_loss`), 3 safe stop (a watchdog or a failed bring-up; one line,
logged at ERROR, says which and when). Configuration errors (2) never get here.

Quiet and thread-safe as a library: what it reports goes through :mod:`logging` (loggers
``psmc_hil.gateway``, ``psmc_hil.events``, ``psmc_hil.report``; the CLI installs the handlers),
it installs no signal handler (the caller passes ``stop``), and the interpreter-wide settings
of the loop are shared by concurrent runs (:mod:`psmc_hil.process_settings`).
"""

from __future__ import annotations

import contextlib
import functools
import logging
import os
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

import can

import psmc_native as native
from drivers.cia402.group import DriveGroup
from drivers.cia402.settings import DriveSettings, JointConfig
from drivers.errors import DriveError
from psmc_hil import __version__, log_loss
from psmc_hil.clock import Clock, RealTimeClock, SimulatedClock
from psmc_hil.config_model import VIRTUAL_INTERFACE, Config
from psmc_hil.control import Psmc
from psmc_hil.cycle import PsmcCycle
from psmc_hil.errors import BusOpenError, HilError
from psmc_hil.exit_codes import EXIT_OK, EXIT_SAFE_STOP
from psmc_hil.frame_reader import BusFrames, LockstepFrames
from psmc_hil.live.echo import EventEcho
from psmc_hil.live.view import live_view
from psmc_hil.log.records import CycleRecord
from psmc_hil.log.schemas import LogLevel
from psmc_hil.log.sinks import SinkSpec
from psmc_hil.log.tap import TappedBus
from psmc_hil.log.writer import LogStats, McapLogger
from psmc_hil.log.writer_host import start_server as start_log_writer
from psmc_hil.log_target import log_target
from psmc_hil.loop import ControlLoop, LoopResult, LoopSettings
from psmc_hil.options import RunOptions
from psmc_hil.process_settings import no_gc, switch_interval
from psmc_hil.rig_behind import TRIP_SOURCE, RunSpan, behind_events
from psmc_hil.rig_seam import LockstepMedium, LockstepRig, virtual_rig
from psmc_hil.rtos import (
    apply_realtime,
    fifo_for_threads,
    lock_memory,
    set_timer_slack,
    unlock_memory,
)
from psmc_hil.scenario import Jump, JumpingTrajectory
from psmc_hil.sdo_abort_keys import explain_bringup_error
from psmc_hil.stop import StopRequest
from psmc_hil.timing import LoopTiming
from psmc_hil.virtual_rig import RealtimeRig
from psmc_hil.watchdogs import WatchdogLimits, Watchdogs

_EVENT_SOURCE = "gateway"
_SHARED_CPU = (
    "the virtual rig's broker shares the loop's only CPU: the loop waits for feedback "
    "without spinning (a spinning loop would keep the drives from answering until the "
    "deadline); give the run two CPUs for the latencies in the README"
)
#: Simulated time the lockstep rig runs on after the gateway's shutdown, ns.
_SETTLE_AFTER_NS = 200_000_000
#: GIL switch interval while the real-time loop runs, s.
_SWITCH_INTERVAL_S = 2e-4
_LOG = logging.getLogger("psmc_hil.gateway")
#: The drivers' and the gateway's events (also in the MCAP log's ``/events``).
_EVENTS_LOG = logging.getLogger("psmc_hil.events")
#: What a run reports on stdout at the CLI: the log file, the end-of-run summary.
REPORT_LOG = logging.getLogger("psmc_hil.report")
#: ``LogLevel`` of an event → :mod:`logging` level.
_LOGGING_LEVELS = {
    LogLevel.DEBUG: logging.DEBUG,
    LogLevel.INFO: logging.INFO,
    LogLevel.WARN: logging.WARNING,
    LogLevel.ERROR: logging.ERROR,
    LogLevel.FATAL: logging.CRITICAL,
}


def build_trajectory(config: Config) -> JumpingTrajectory:
    """The configured trajectory with the scenario's jumps of the commanded position."""
    jumps = [Jump(j.t, tuple(j.offset)) for j in config.scenario.jumps]
    return JumpingTrajectory(config.trajectory.build(), jumps)


def drive_settings(config: Config) -> DriveSettings:
    """``drivers.cia402.DriveSettings`` from the ``drives:``, ``loop:`` and ``bus:`` sections."""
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
        safe_stop_sdo_timeout_s=d.safe_stop_sdo_timeout,
        host_node_id=d.host_node_id,
        host_heartbeat_period_s=d.host_heartbeat_period,
        consumer_heartbeat_s=d.consumer_heartbeat,
        abort_connection_option=d.abort_connection_option,
        allow_unprotected=d.allow_unprotected,
    )


def joint_configs(config: Config) -> list[JointConfig]:
    """``drivers.cia402.JointConfig`` per joint."""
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
    """The drivers' and the gateway's event sink: stamps, logs to MCAP, and to ``logging``.

    The MCAP log gets every event at once; the ``logging`` records go through an
    :class:`~psmc_hil.live.echo.EventEcho`, so they reach the handlers (the CLI's stderr) as
    they happen, from the echo's thread: a slow handler never blocks the loop or the safe
    stop. :meth:`close`, the run's last step, waits until they are out.
    """

    def __init__(self, logger: McapLogger, now_ns: Callable[[], int]) -> None:
        self._logger = logger
        self._now_ns = now_ns
        self._echo = EventEcho(_EVENTS_LOG)

    def event(self, level: int, name: str, text: str) -> None:
        self._logger.event(level, name, text, self._now_ns())
        py_level = _LOGGING_LEVELS.get(LogLevel(level), logging.INFO)
        if _EVENTS_LOG.isEnabledFor(py_level):
            self._echo.put(py_level, f"psmc-hil: {LogLevel(level).name.lower()}: {name}: {text}")

    def close(self) -> None:
        """Wait until every event line has been handed to ``logging``."""
        self._echo.close()


@contextlib.contextmanager
def _prompt_wakeups(realtime: bool) -> Iterator[None]:
    """In real time, wake the loop thread promptly: it must not wait the interpreter's default
    5 ms for the GIL while another thread of this process runs (the event echo; the log writer
    where it is a thread: a stream, a daemonic process) (switch every 200 µs), nor the kernel's
    default 50 µs timer slack on each sleep (1 ns; per thread)."""
    if not realtime:
        yield
        return
    with switch_interval(_SWITCH_INTERVAL_S):
        slack = set_timer_slack(1)
        try:
            yield
        finally:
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


class _NoFrames:
    """The tap's log without the frames (``log_frames=False``): its events still go in."""

    def __init__(self, logger: McapLogger) -> None:
        self._logger = logger

    def frame(self, direction: Literal["rx", "tx"], msg: can.Message, t_ns: int) -> None:
        """Dropped."""

    def event(self, level: int, name: str, text: str, t_ns: int) -> None:
        self._logger.event(level, name, text, t_ns)


@dataclass
class _Rig:
    """What the chosen mode provides: the bus, the clock and how to tear it down."""

    bus: can.BusABC
    clock: Clock
    stamp_offset_ns: int
    medium: LockstepMedium | None = None
    rig: LockstepRig | None = None
    close: Callable[[], None] = lambda: None
    #: when the real-time virtual rig fell behind real time (:mod:`psmc_hil.rig_behind`).
    behind: Callable[[], Sequence[tuple[int, int]]] = lambda: ()
    #: the loop may spin while it waits for feedback (``loop.spin``): not when the real-time
    #: rig's broker shares the loop's CPU (it would not run until the deadline).
    may_spin: bool = True


def _lockstep_rig(config: Config, start: tuple[float, float]) -> _Rig:
    """The in-process virtual rig (through :mod:`psmc_hil.rig_seam`) on a simulated clock."""
    if config.rig is None:
        raise HilError("the configuration has no virtual rig")
    rig = virtual_rig().open_lockstep(
        config.rig,
        seed=config.scenario.seed,
        channel=config.bus.channel,
        bitrate=config.bus.bitrate,
        start=start,
        settle_ns=_SETTLE_AFTER_NS,
    )
    return _Rig(rig.bus, SimulatedClock(rig.medium), 0, rig.medium, rig, rig.close)


def _realtime_clock(config: Config) -> RealTimeClock:
    return RealTimeClock(
        margin_ns=round(config.loop.sleep_margin * 1e9), spin=config.loop.spin
    )


def _realtime_virtual_rig(config: Config, start: tuple[float, float]) -> _Rig:
    processes = RealtimeRig(
        virtual_rig().command(), config.resolved_yaml(), [j.node_id for j in config.joints], start
    )
    bus: can.BusABC | None = None
    try:
        processes.start_broker()
        # One line, so python-can tools (can.logger, can.viewer) can attach to the live run.
        REPORT_LOG.info(
            "psmc-hil: virtual bus broker: %s (python -m can.logger -i virtual_bus -c %s)",
            processes.socket,
            processes.socket,
        )
        bus = can.Bus(interface=VIRTUAL_INTERFACE, channel=processes.socket)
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

    return _Rig(
        opened,
        clock,
        time.time_ns() - clock.now_ns(),
        close=close,
        behind=lambda: virtual_rig().read_behind(processes.behind_log),
        may_spin=processes.beside_loop,
    )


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


def _nothing() -> None:
    pass


def _realtime_process(config: Config) -> tuple[list[tuple[bool, str]], Callable[[], None]]:
    """The loop's real-time settings (this thread), and with SCHED_FIFO the process's other
    threads just below it (:func:`psmc_hil.rtos.fifo_for_threads`).

    :return: the results, one per setting, and ``restore()``: every thread's scheduling as it
        was and the memory unlocked (the CPU affinity stays), so a process that calls
        ``psmc_hil.run`` (a notebook) gets its own settings back.
    """
    loop = config.loop
    me = threading.get_native_id()
    before = os.sched_getscheduler(me), os.sched_getparam(me)
    locked = lock_memory() if loop.mlockall else None
    results = ([locked] if locked else []) + apply_realtime(loop.priority, False, loop.cpu)
    others = {
        t.native_id: t.name
        for t in threading.enumerate()
        if t is not threading.current_thread() and t.native_id is not None
    }
    restore_others: Callable[[], None] = _nothing
    if loop.priority is not None and os.sched_getscheduler(me) == os.SCHED_FIFO and others:
        ok, message, restore_others = fifo_for_threads(others, max(1, loop.priority - 1))
        results.append((ok, message))

    def restore() -> None:
        restore_others()
        with contextlib.suppress(OSError):
            os.sched_setscheduler(me, before[0], before[1])
        if locked is not None and locked[0]:
            unlock_memory()

    return results, restore


def run_gateway(config: Config, options: RunOptions, stop: StopRequest | None = None) -> int:
    """Run the configured experiment once; see the module docstring for the exit codes.

    :param stop: ends the loop early, in order, when set; default: never.

    :raises HilError: the bus (:class:`BusOpenError`) or the rig cannot be opened, the log
        cannot be created (nothing has moved yet; the CLI prints the line).
    """
    started = datetime.now(UTC)
    out = log_target(config, started, options.out, force=options.force)
    out.parent.mkdir(parents=True, exist_ok=True)
    kinematics = config.robot.build_for_check()
    trajectory = build_trajectory(config)
    law = config.build_law()
    lockstep = config.is_virtual and not options.realtime
    live = live_view(options, lockstep)  # checked before anything moves
    first = trajectory.position(config.scenario.t0)
    if not lockstep:
        start_log_writer()  # before the rig pins this process to the loop's CPUs (writer_host)
    rig = _open_rig(config, lockstep, (first[0], first[1]))
    clock = rig.clock = live.paced(rig.clock)
    offset = rig.stamp_offset_ns

    def stamp() -> int:
        return clock.now_ns() + offset

    logger = _open_log(out, config, options, rig, started, lockstep, live.sinks)
    REPORT_LOG.info("psmc-hil: logging to %s", out)
    events = _Events(logger, stamp)
    frame_log = logger if options.log_frames else _NoFrames(logger)
    bus = TappedBus(rig.bus, frame_log, stamp, rx_stamp="frame" if lockstep else "now")
    code = EXIT_SAFE_STOP
    result: LoopResult | None = None
    group: DriveGroup | None = None
    stop_failed = 0
    request = stop if stop is not None else StopRequest()
    signals = contextlib.ExitStack()  # armed from the loop until the log is closed
    restore_scheduling: Callable[[], None] = _nothing
    try:
        group = DriveGroup(bus, joint_configs(config), drive_settings(config), events, clock)
        events.event(
            LogLevel.INFO, _EVENT_SOURCE, f"bus load of the configuration: {group.bus_load}"
        )
        if not lockstep:  # before the drives are enabled: locking the memory takes ~0.1 s
            results, restore_scheduling = _realtime_process(config)
            for ok, message in results:
                events.event(LogLevel.INFO if ok else LogLevel.WARN, "realtime", message)
        if not rig.may_spin:
            events.event(LogLevel.WARN, "realtime", _SHARED_CPU)
        # The collector's full passes (20-30 ms each) before the drives are enabled and after
        # they are stopped, none while they are enabled: an enabled drive holds its torque.
        with no_gc():
            group.bring_up()
            REPORT_LOG.info("psmc-hil: drive-side protection: %s", group.protection_line())
            logger.add_metadata("psmc_hil.drives", _drive_metadata(group.constants()))
            signals.enter_context(request.armed())
            result, stop_failed = _loop_and_stop(
                config, options, rig, bus, group, kinematics, trajectory, law, logger, events,
                request,
            )
        code = _finish(result, group, events)
        _rig_behind(rig, result, config, events)
    except DriveError as exc:
        reason = explain_bringup_error(exc, config)
        events.event(LogLevel.FATAL, _EVENT_SOURCE, f"bring-up failed: {reason}")
        _LOG.error("psmc-hil: safe stop: bring-up failed: %s", reason)
        code = EXIT_SAFE_STOP
    finally:
        # Each step on its own: a failing one never skips the others; the log is always closed.
        failed = stop_failed  # the stop of the loop's end, or here if the loop never ran
        failed += _teardown_step("safe stop", group.shutdown if group is not None else None, events)
        for name in request.during_shutdown:
            text = f"{name} during the shutdown: recorded, the stop went on"
            events.event(LogLevel.WARN, _EVENT_SOURCE, text)
        log_loss.report_in_log(logger, events)
        stats = logger.close()
        signals.close()
        restore_scheduling()  # after the safe stop, which ran at the loop's priority
        failed += _teardown_step("bus shutdown", bus.shutdown, None)
        failed += _teardown_step("rig close", rig.close, None)
        events.close()
    code = _final_code(EXIT_SAFE_STOP if failed else code, group, logger.failed, stats)
    code = log_loss.exit_code(code, stats)
    _report(out, result, stats, rig)
    if result is not None and result.trip is not None:  # the run's last lines: why it stopped
        _LOG.error("psmc-hil: %s", result.trip.line(result.t_start_ns, config.scenario.t0))
    if group is not None:  # and what the stop confirmed, per node
        for outcome in group.stop_outcomes:
            if code == EXIT_SAFE_STOP:
                _LOG.error("psmc-hil: safe stop: %s", outcome.text)
            else:
                REPORT_LOG.info("psmc-hil: shutdown: %s", outcome.text)
    return code


def _open_rig(config: Config, lockstep: bool, start: tuple[float, float]) -> _Rig:
    """The run's bus and clock: the lockstep or real-time virtual rig, or the configured bus."""
    if lockstep:
        return _lockstep_rig(config, start)
    if config.is_virtual:
        return _realtime_virtual_rig(config, start)
    return _hardware_rig(config)


def _open_log(
    out: Path,
    config: Config,
    options: RunOptions,
    rig: _Rig,
    started: datetime,
    lockstep: bool,
    sinks: Sequence[SinkSpec],
) -> McapLogger:
    """The run's MCAP log; ``rig`` closed if it cannot be created.

    :raises HilError: the log cannot be created.
    """
    try:
        return McapLogger(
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
                "psmc_hil.run": _run_metadata(config, options, rig.clock, started),
            },
            sinks=sinks,
        )
    except HilError:
        rig.close()
        raise


def _final_code(code: int, group: DriveGroup | None, log_failed: bool, stats: LogStats) -> int:
    """``code``, but never 0 with a drive not confirmed disabled or a log that lost data."""
    unconfirmed = [o.node_id for o in group.stop_outcomes if not o.confirmed] if group else []
    if unconfirmed and code == EXIT_OK:
        code = EXIT_SAFE_STOP
        _LOG.error(
            "psmc-hil: safe stop: node(s) %s not confirmed disabled at the end of the run",
            ", ".join(map(str, unconfirmed)),
        )
    if log_failed and code == EXIT_OK:
        code = EXIT_SAFE_STOP
        _LOG.error(
            "psmc-hil: log_failed: the log lost data it was given: %s", "; ".join(stats.errors)
        )
    return code


def _teardown_step(what: str, step: Callable[[], object] | None, events: _Events | None) -> int:
    """Run one teardown step; 1 (reported on stderr and in ``/events``) if it raised, else 0."""
    if step is None:
        return 0
    try:
        step()
    except Exception as exc:  # any: the other steps must still run; reported, exit 3
        text = f"{what} failed: {type(exc).__name__}: {exc}"
        _LOG.error("psmc-hil: safe stop: %s", text)
        if events is not None:
            events.event(LogLevel.FATAL, _EVENT_SOURCE, text)
        return 1
    return 0


def _drive_metadata(constants: list[dict[str, Any]]) -> dict[str, str]:
    flat: dict[str, str] = {}
    for node in constants:
        prefix = f"node{node['node_id']}"
        for key, value in node.items():
            if key != "node_id":
                flat[f"{prefix}.{key}"] = str(value)
    return flat


def _loop_and_stop(
    config: Config,
    options: RunOptions,
    rig: _Rig,
    bus: can.BusABC,
    group: Any,
    kinematics: Any,
    trajectory: JumpingTrajectory,
    law: Psmc,
    logger: McapLogger,
    events: _Events,
    stop: StopRequest,
) -> tuple[LoopResult, int]:
    """Run the loop, then stop the drives at once (:func:`_stop_drives`); the loop's result,
    and 1 if the stop raised (reported as a teardown step is), else 0."""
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
        spin_feedback=isinstance(clock, RealTimeClock) and config.loop.spin and rig.may_spin,
    )
    progress = (
        _Progress(config.scenario.t0, config.scenario.duration) if options.progress else None
    )
    names = [j.name for j in config.joints]
    watchdogs = Watchdogs(limits)
    cycle = PsmcCycle(
        law,
        kinematics,
        trajectory,
        watchdogs,
        names,
        CycleRecord(2, len(names)),
        config.scenario.t0,
        config.loop.period,
    )
    frames = LockstepFrames(bus, clock) if clock.kind == "simulated" else BusFrames(bus)
    loop = ControlLoop(
        settings, clock, bus, frames, group, cycle, watchdogs, logger, stop, progress
    )
    # Spinning to each deadline, the real-time clock reads the bus for the loop (not during
    # the safe stop, which reads the bus itself).
    spinning = clock if isinstance(clock, RealTimeClock) and settings.spin_feedback else None
    with _prompt_wakeups(clock.kind == "realtime"):
        if kernel_sync:
            clock.sleep_until(t_start - period_ns)
            group.start_kernel_sync(config.loop.period)
        if spinning is not None:
            spinning.while_spinning = loop.poll_frames
        try:
            result = loop.run()
        finally:
            if spinning is not None:
                spinning.while_spinning = None
        failed = _teardown_step(
            "safe stop",
            functools.partial(_stop_drives, result, group, events, config.scenario.t0, stop),
            events,
        )
    if progress is not None:
        progress.done()
    return result, failed


def _stop_drives(
    result: LoopResult, group: DriveGroup, events: _Events, t0: float, stop: StopRequest
) -> None:
    """The drives' stop, the moment the loop ends: still at the loop's priority, before the
    collector runs (``no_gc``'s exit took 20-30 ms) and the run is reported. A drive holds its
    last torque until it hears from the stop, and its SYNC and RPDO watchdogs (20 ms on the
    virtual rig) fault it if the stop comes later than that."""
    stop.loop_ended()
    trip = result.trip
    if trip is not None:
        # The cause first (the event's echo to stderr never waits); the time the drivers'
        # event names is the trip's in experiment time, as on every other line of the run.
        events.event(LogLevel.FATAL, f"watchdog.{trip.name}", trip.line(result.t_start_ns, t0))
        group.safe_stop(round(t0 * 1e9) + trip.t_ns - result.t_start_ns)
        return
    if result.interrupted:
        text = f"stopped by {stop.reason or 'request'}: orderly shutdown"
        events.event(LogLevel.INFO, _EVENT_SOURCE, text)
    group.shutdown()


def _finish(result: LoopResult, group: DriveGroup, events: _Events) -> int:
    """The loop's figures to ``/events``; the run's exit code so far."""
    for line in _timing_lines(result.timing):
        events.event(LogLevel.INFO, "timing", line)
    counters = ", ".join(f"{name} {count}" for name, count in group.counters.items())
    events.event(LogLevel.INFO, "cia402.group", f"counters: {counters}")
    return EXIT_OK if result.trip is None else EXIT_SAFE_STOP


def _rig_behind(rig: _Rig, result: LoopResult, config: Config, events: _Events) -> None:
    """The times the real-time virtual rig fell behind, and whether the stop came of one."""
    period = round(config.loop.period * 1e9)
    run = RunSpan(
        result.t_start_ns,
        result.t_start_ns + (result.cycles + 1) * period,
        config.scenario.t0,
        period,
        config.watchdogs.feedback_missing_cycles + 1,
    )
    for source, text in behind_events(rig.behind(), run, result.trip, not rig.may_spin):
        # The line that explains a safe stop is as loud as the stop's own (shown with -q).
        level = LogLevel.ERROR if source == TRIP_SOURCE else LogLevel.WARN
        events.event(level, source, text)


def _report(out: Path, result: LoopResult | None, stats: LogStats, rig: _Rig) -> None:
    """The end-of-run summary to ``psmc_hil.report`` (computed from the log just written,
    only when someone listens: the CLI prints it on stdout)."""
    if not REPORT_LOG.isEnabledFor(logging.INFO):
        return
    from psmc_hil.run_summary import summary_lines

    for line in summary_lines(out, result, stats, rig.medium):
        REPORT_LOG.info("  %s", line)
