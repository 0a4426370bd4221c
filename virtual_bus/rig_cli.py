"""``python -m virtual_bus drives --config FILE --socket PATH``: the virtual rig in real time.

Loads the gateway's YAML file, builds the rig it describes (:mod:`virtual_bus.spec`), connects
to a broker (``python -m virtual_bus serve --socket PATH``) and runs the simulated drives and
the plant on the wall clock until SIGINT or SIGTERM (exit 0). A bad file or an unreachable
broker is one line on stderr and exit 2.

The start pose is ``rig.start`` of the file, else ``--start X Y``, else the centre of the
paper's figure-eight. The first SYNC the drives receive is at the file's ``scenario.t0``
(experiment time of the gateway's first cycle, default 0): fault, wall and force windows
count from the experiment's time 0, as in the lockstep rig.

The same rig can also live inside the broker's process (``python -m virtual_bus serve
--drives FILE``): :func:`host_on_medium` attaches every drive to the broker's medium as an
in-process port, so a SYNC from a client reaches the drives and their TPDOs reach the bus
without a second socket hop.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import Any, NamedTuple

import can
import yaml

from virtual_bus.drive import SimDrive
from virtual_bus.errors import (
    SpecError,
    VirtualBusError,
    VirtualBusInitializationError,
    VirtualBusOperationError,
)
from virtual_bus.medium import Medium
from virtual_bus.plant import FiveBarPlant
from virtual_bus.port import Port
from virtual_bus.rig import Rig, ShiftedClock, start_angles
from virtual_bus.serving import without_collector
from virtual_bus.spec import RigSpec

LOG = logging.getLogger(__name__)
_PROG = "python -m virtual_bus drives"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``drives`` command's options to ``parser``."""
    parser.add_argument("--config", required=True, help="gateway YAML file describing the rig")
    parser.add_argument("--socket", required=True, help="Unix socket of the broker")
    parser.add_argument(
        "--start",
        nargs=2,
        type=float,
        metavar=("X", "Y"),
        help="start point of the tool in m, when the file has no rig.start",
    )


def load_spec(path: str) -> tuple[RigSpec, float]:
    """The rig of a YAML file, and the experiment time of the first cycle (``scenario.t0``).

    :raises SpecError: unreadable file, not a mapping, or an invalid rig (``.path`` is the
        key path; the file is named in the message by :func:`run`).
    """
    rig_file = load_rig_file(path)
    return rig_file.spec, rig_file.t0


class RigFile(NamedTuple):
    """What the broker needs of a gateway YAML file to host its rig."""

    spec: RigSpec
    #: experiment time of the first cycle, s (``scenario.t0``, default 0)
    t0: float
    #: seed of the bus faults (``scenario.seed``, default 0)
    seed: int
    #: the host's SYNC period, s (``loop.period``, default 0.001)
    period: float


def load_rig_file(path: str) -> RigFile:
    """The rig of a gateway YAML file and the few keys around it that the rig uses.

    :raises SpecError: as :func:`load_spec`.
    """
    try:
        with open(path, encoding="utf-8") as f:
            document: Any = yaml.safe_load(f)
    except OSError as exc:
        raise SpecError("", f"cannot read: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise SpecError("", f"not valid YAML: {exc}".replace("\n", " ")) from None
    if not isinstance(document, dict):
        raise SpecError("", "must be a YAML mapping")
    scenario = document.get("scenario") or {}
    if not isinstance(scenario, dict):
        scenario = {}
    t0 = scenario.get("t0", 0.0)
    if isinstance(t0, bool) or not isinstance(t0, int | float) or not math.isfinite(t0):
        raise SpecError("scenario.t0", f"must be a number of seconds, got {t0!r}")
    seed = scenario.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise SpecError("scenario.seed", f"must be an integer, got {seed!r}")
    loop = document.get("loop") or {}
    period = loop.get("period", 0.001) if isinstance(loop, dict) else 0.001
    if (isinstance(period, bool) or not isinstance(period, int | float)
            or not math.isfinite(period) or period <= 0):
        raise SpecError("loop.period", f"must be a positive number of seconds, got {period!r}")
    spec = RigSpec.from_config_mapping(document, base_dir=Path(path).parent)
    return RigFile(spec, float(t0), seed, float(period))


#: How far ahead of the expected SYNC the ticker leaves the plant, ns.
PLANT_LEAD_NS = 200_000
#: The ticker never schedules itself closer than this to now, ns.
_MIN_TICK_GAP_NS = 100_000
#: The poll window around the expected end of the next SYNC: from this long before it ...
POLL_BEFORE_NS = 100_000
#: ... to this long after it, ns.
POLL_AFTER_NS = 100_000
#: The SYNC's COB-ID the ticker watches for (CiA 301 default; with another one the plant is
#: integrated every period and no poll window is asked for: slower, never wrong).
SYNC_COB_ID = 0x80
#: Where scenario time 0 is parked between power-up and the first SYNC: a day ahead, ns.
_PARKED_SCENARIO_NS = 86_400 * 1_000_000_000

#: ``expect(start_ns, end_ns)``: the broker should poll, not sleep, between these medium times
#: (:meth:`virtual_bus.broker.Broker.poll_window`).
PollWindow = Callable[[int, int], None]


class PlantTicker:
    """Integrates the plant on the medium's clock ahead of the drives' samples.

    The drives integrate the plant when they sample it (at SYNC, and when a torque command
    changes), about 25 µs per simulated ms here, before their TPDOs go out. Two things made
    that cost land where it hurts, in front of the TPDOs:

    - between power-up and the first SYNC (the host's bring-up, a second or more) nobody
      samples: integrated all at once at the first SYNC, the first replies came tens of ms
      late;
    - at 1 kHz, each SYNC integrated the whole period before the TPDO could be packed.

    So a medium timer integrates the plant up to now once per ``period``: while SYNCs come
    once per period, :data:`PLANT_LEAD_NS` before the next one is due (predicted from the end
    of the last one), so a SYNC integrates only the last fraction of the period; without
    SYNCs, every period. The motion does not change: the torque is constant between the
    drives' updates, and the plant integrates on its own fixed sub-step grid however the
    interval is split (a split only cuts one sub-step in two). One wake-up per period of the
    thread that drives the medium.

    At that tick it can also tell the broker when the next SYNC should arrive (``expect``), so
    that the broker polls its sockets then instead of sleeping: a thread woken from sleep on
    this virtual machine starts tens of µs late, and the SYNC would enter arbitration that
    much later than it was sent.

    :param plant: the rig's plant.
    :param clock: a port on the rig's clock (any of the drives').
    :param period: the host's SYNC period, ns (``loop.period``).
    :param origin_ns: medium time of the rig clock's 0, ns.
    :param expect: where to report the poll window, or ``None``.
    """

    def __init__(self, plant: FiveBarPlant, clock: ShiftedClock, period: int, origin_ns: int,
                 expect: PollWindow | None = None) -> None:
        self._plant = plant
        self._clock = clock
        self._period = period
        self._origin = origin_ns
        self._expect = expect
        self.last_sync_ns: int | None = None  #: rig time the last SYNC ended at

    def start(self) -> None:
        """Schedule the first tick, one period from now."""
        self._clock.schedule(self._clock.now_ns() + self._period, self.tick)

    def watch(self, on_frame: Callable[[can.Message], None]) -> Callable[[can.Message], None]:
        """A port callback that notes each SYNC's end, then hands the frame to ``on_frame``."""
        clock = self._clock

        def watching(msg: can.Message) -> None:
            if msg.arbitration_id == SYNC_COB_ID and not msg.is_extended_id:
                self.last_sync_ns = clock.now_ns()
                if self._expect is not None:
                    self._expect(0, 0)  # it came: the broker may sleep again
            on_frame(msg)

        return watching

    def next_sync(self, now: int) -> int | None:
        """Rig time the next SYNC should end at, after ``now``: one period after the last
        one (or a whole number of periods, if some did not come); ``None`` when none came in
        the last three periods."""
        period = self._period
        last = self.last_sync_ns
        if last is None or now - last >= 3 * period:
            return None
        expected = last + period
        while expected <= now:
            expected += period
        return expected

    def tick(self) -> None:
        """Medium timer: integrate the plant up to now, schedule the next tick, and report
        when the next SYNC should come."""
        now = self._clock.now_ns()
        try:
            self._plant.advance_to(now)
        except VirtualBusOperationError:
            return  # the mechanism failed: the drives find out at their next sample
        expected = self.next_sync(now)
        if expected is None:
            self._clock.schedule(now + self._period, self.tick)
            return
        following = expected - PLANT_LEAD_NS
        while following < now + _MIN_TICK_GAP_NS:
            following += self._period
        self._clock.schedule(following, self.tick)
        if self._expect is not None:
            sync_end = expected + self._origin
            self._expect(sync_end - POLL_BEFORE_NS, sync_end + POLL_AFTER_NS)


def host_on_medium(
    medium: Medium,
    spec: RigSpec,
    *,
    start: tuple[float, float] | None = None,
    first_sync_at: float = 0.0,
    sync_period: float = 0.001,
    expect: PollWindow | None = None,
) -> Rig:
    """Power the rig's drives up on a wall-clock medium, each on its own in-process port.

    Every drive callback (frames at their end time, timers) then runs in the thread that
    drives the medium (the broker's), under the medium's lock, as on the lockstep rig; a
    drive's frames enter arbitration at the wall-clock instant it sends them. The power-up
    itself is a medium timer, so it too runs in that thread; it happens the next time the
    medium runs its due events (at once on a medium that runs its own thread, at the first
    turn of the broker's loop otherwise).

    The rig's clock (drives and plant) reads 0 at power-up; scenario time is set by the first
    SYNC, which is at ``first_sync_at`` s of experiment time (the gateway's ``scenario.t0``),
    as in :meth:`Rig.attach_bus`.

    :param medium: a wall-clock medium (the broker's). Bus faults belong to it.
    :param spec: the rig.
    :param start: start point of the tool, m (when the spec has no ``rig.start``).
    :param first_sync_at: experiment time of the first SYNC, s.
    :param sync_period: the host's SYNC period, s (``loop.period``): when the
        :class:`PlantTicker` integrates the plant ahead of the next SYNC. Another period only
        makes that less effective, never wrong.
    :param expect: told, once per period, when the next SYNC should reach the bus
        (:class:`PlantTicker`); the broker's :meth:`~virtual_bus.broker.Broker.poll_window`.
    :raises SpecError: unreachable start pose.
    :raises VirtualBusError: lockstep or closed medium.
    """
    if medium.clock != "wall":
        raise VirtualBusInitializationError("host_on_medium() needs a wall-clock medium")
    plant = FiveBarPlant(spec.plant, start_angles(spec, None, start), spec.plant_events)
    drives = [SimDrive(d, plant, spec.faults) for d in spec.drives]
    ports: list[Port] = []

    def close() -> None:
        for port in ports:
            port.close()

    rig = Rig(spec, plant, drives, [close])
    shift = round(first_sync_at * 1e9)
    period_ns = max(1, round(sync_period * 1e9))

    def power_up() -> None:
        # In the medium's thread, lock held: no frame reaches a drive before all have booted.
        origin = medium.now_ns()
        clocks = []
        for drive in drives:
            port = Port(medium, drive.on_frame, name=f"drive{drive.node_id}")
            ports.append(port)
            clocks.append(ShiftedClock(port, origin))
            drive.start(clocks[-1])
        # Placed once now, far ahead so that no window opens before the first SYNC moves
        # it: the first placement runs cold code (about 0.5 ms here).
        rig.start_scenario(clocks[0].now_ns() + _PARKED_SCENARIO_NS)

        def first_sync(t_ns: int) -> None:
            # Placing the scenario takes about 0.2 ms (the plant and every drive): done
            # half a period later, after this SYNC's replies, with its time 0 exact. A window
            # that would open within that half period opens that much late.
            clocks[0].schedule(t_ns + period_ns // 2, lambda: rig.start_scenario(t_ns - shift))

        drives[0].on_first_sync = first_sync
        ticker = PlantTicker(plant, clocks[0], period_ns, origin, expect)
        ports[0].on_frame = ticker.watch(drives[0].on_frame)
        ticker.start()

    medium.schedule(0, power_up)
    return rig


def run(args: argparse.Namespace) -> int:
    """Run the rig until SIGINT/SIGTERM.

    :return: 0 after a signal, 2 on a bad configuration or broker, 1 when the bus is lost
        (one line on stderr).
    """
    try:
        spec, t0 = load_spec(args.config)
    except SpecError as exc:
        where = f"{args.config}: {exc.path}" if exc.path else args.config
        print(f"{_PROG}: {where}: {exc.problem}", file=sys.stderr)
        return 2
    stop = threading.Event()
    # The drives answer SYNC on the port's threads: a waking thread must not wait the
    # interpreter's default 5 ms for the GIL.
    sys.setswitchinterval(2e-4)

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        LOG.info("signal %d: stopping the drives", signum)
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        bus = can.Bus(interface="virtual_bus", channel=args.socket)
    except (can.CanError, OSError) as exc:
        print(f"{_PROG}: cannot reach the broker at {args.socket}: {exc}", file=sys.stderr)
        return 2
    try:
        start = (args.start[0], args.start[1]) if args.start else None
        rig = Rig.attach_bus(bus, spec, start=start, first_sync_at=t0)
    except (SpecError, VirtualBusError) as exc:
        bus.shutdown()
        print(f"{_PROG}: {args.config}: {exc}", file=sys.stderr)
        return 2
    nodes = ", ".join(str(d.node_id) for d in rig.drives)
    LOG.info("simulated drives (nodes %s) on %s", nodes, args.socket)
    try:
        with without_collector():
            while not stop.wait(0.2):
                if not rig.connected:
                    print(f"{_PROG}: lost the bus at {args.socket}", file=sys.stderr)
                    return 1
    finally:
        rig.close()
        bus.shutdown()
    return 0
