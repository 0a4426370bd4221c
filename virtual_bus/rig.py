"""The virtual rig: the simulated drives and the manipulator plant they move, on one bus.

Two ways to attach, one rig:

- :meth:`Rig.build` on an in-process :class:`~virtual_bus.medium.Medium` (lockstep for CI and
  ``psmc-hil --virtual``): one :class:`~virtual_bus.port.Port` per drive; every callback runs
  under the medium's lock, so the shared plant sees one caller at a time.
- :meth:`Rig.attach_bus` over any python-can bus on the wall clock (the broker, a vcan): one
  :class:`~virtual_bus.port.BusPort` whose single dispatch lock serialises all drives; the rig's
  clock (drives and plant) starts at 0 when it attaches.

Scenario time 0 (fault windows, walls, forces) is set by :meth:`Rig.start_scenario`. ``build``
sets it to the medium's time at construction; the gateway calls it again when its experiment
starts. ``attach_bus`` sets it at the first SYNC by default (the host starts its cycle then).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence

import can

from psmc_hil.errors import KinematicsError, NonFiniteInputError
from psmc_hil.kinematics import PAPER_CENTER, FiveBar
from virtual_bus.drive import SimDrive
from virtual_bus.errors import SpecError, VirtualBusInitializationError
from virtual_bus.medium import DEFAULT_BITRATE, ClockKind, Medium, Timer, Timing
from virtual_bus.plant import FiveBarPlant
from virtual_bus.port import BusPort, Port
from virtual_bus.spec import RigSpec

Point = tuple[float, float]

_POWER_UP_TIMEOUT = 10.0  # s, wall clock


class ShiftedClock:
    """A port seen on a clock that reads 0 at ``origin_ns`` (the plant integrates from 0):
    what a simulated drive gets as its port when the medium's clock does not start at 0."""

    def __init__(self, port: BusPort | Port, origin_ns: int) -> None:
        self._port = port
        self._origin = origin_ns

    def send(self, msg: can.Message) -> None:
        """Send on the underlying port."""
        self._port.send(msg)

    def now_ns(self) -> int:
        """Rig time, ns since attachment."""
        return self._port.now_ns() - self._origin

    def schedule(self, t_ns: int, callback: Callable[[], None]) -> Timer:
        """Run ``callback()`` at rig time ``t_ns``."""
        return self._port.schedule(t_ns + self._origin, callback)


def start_angles(spec: RigSpec, q0: Point | None = None, start: Point | None = None) -> Point:
    """Joint angles the plant starts at.

    :param spec: the rig.
    :param q0: explicit joint angles, rad (win over everything).
    :param start: the gateway's start point, m (used when ``rig.start`` is not set).
    :return: ``q0``, or the inverse kinematics of ``rig.start`` / ``start`` / the paper's centre
        on the plant's own geometry.
    :raises SpecError: the start point is outside the plant's workspace.
    """
    if q0 is not None:
        return (float(q0[0]), float(q0[1]))
    point = spec.start or start or PAPER_CENTER
    try:
        return FiveBar(spec.plant.geometry).inverse(point)
    except (KinematicsError, NonFiniteInputError) as exc:
        raise SpecError("rig.start", f"{point} is not reachable by the plant: {exc}") from None


class Rig:
    """Drives and plant of the virtual rig, attached to a bus.

    Use :meth:`build` or :meth:`attach_bus`; :meth:`close` detaches.

    :param spec: the rig specification.
    :param plant: the plant the drives move.
    :param drives: one per joint, in ``joints:`` order.
    :param closers: what :meth:`close` closes (ports).
    :param connected: whether the drives still hear the bus.
    """

    def __init__(
        self,
        spec: RigSpec,
        plant: FiveBarPlant,
        drives: Sequence[SimDrive],
        closers: Sequence[Callable[[], None]],
        connected: Callable[[], bool] = lambda: True,
    ) -> None:
        self.spec = spec
        self.plant = plant
        self.drives = tuple(drives)
        self._closers = tuple(closers)
        self._connected = connected

    @property
    def connected(self) -> bool:
        """The drives still hear the bus (always True on an in-process medium)."""
        return self._connected()

    @classmethod
    def build(
        cls,
        medium: Medium,
        spec: RigSpec,
        q0: Point | None = None,
        *,
        start: Point | None = None,
    ) -> Rig:
        """Attach the drives and the plant to a medium; the drives boot at once.

        :param medium: the bus segment (lockstep or wall). Bus faults belong to the medium:
            create it with ``faults=spec.bus_faults`` (:func:`create_medium`).
        :param spec: the rig.
        :param q0: start joint angles, rad (default: from ``start``, see :func:`start_angles`).
        :param start: the gateway's start point of the tool, m.
        :raises SpecError: unreachable start pose.
        :raises VirtualBusOperationError: the medium is closed.
        """
        plant = FiveBarPlant(spec.plant, start_angles(spec, q0, start), spec.plant_events)
        drives = [SimDrive(d, plant, spec.faults) for d in spec.drives]
        ports = []
        for drive in drives:
            port = Port(medium, drive.on_frame, name=f"drive{drive.node_id}")
            ports.append(port)
            drive.start(port)
        rig = cls(spec, plant, drives, [p.close for p in ports])
        rig.start_scenario(medium.now_ns())
        return rig

    @classmethod
    def attach_bus(
        cls,
        bus: can.BusABC,
        spec: RigSpec,
        q0: Point | None = None,
        *,
        start: Point | None = None,
        scenario_at_first_sync: bool = True,
        first_sync_at: float = 0.0,
    ) -> Rig:
        """Run the drives and the plant over a python-can bus, on the wall clock.

        :param bus: any python-can bus (the caller keeps it and shuts it down after
            :meth:`close`).
        :param spec: the rig.
        :param q0: start joint angles, rad.
        :param start: start point of the tool, m.
        :param scenario_at_first_sync: scenario time is set by the first SYNC the drives see
            (else: 0 is the moment of attachment).
        :param first_sync_at: scenario time of that first SYNC, s (the gateway's
            ``scenario.t0``: its first cycle is at experiment time t0, so the scenario's 0 is
            −t0 after it).
        :raises SpecError: unreachable start pose.
        :raises VirtualBusInitializationError: the drives did not power up (see the log).
        """
        plant = FiveBarPlant(spec.plant, start_angles(spec, q0, start), spec.plant_events)
        drives = [SimDrive(d, plant, spec.faults) for d in spec.drives]
        port = BusPort(bus, name="rig")
        clock = ShiftedClock(port, port.now_ns())

        def fan_out(msg: can.Message) -> None:
            for drive in drives:
                drive.on_frame(msg)

        rig = cls(spec, plant, drives, [port.close], lambda: port.receiving)
        started = threading.Event()
        powered = threading.Event()

        def power_up() -> None:
            # On the port's timer thread, under its dispatch lock: no frame or timer callback
            # of a drive can run before every drive has booted.
            # Frames that arrive meanwhile (an SDO request right after the boot-up) wait for
            # the dispatch lock, so on_frame is set first.
            port.on_frame = fan_out
            try:
                for drive in drives:
                    drive.start(clock)
                if scenario_at_first_sync:
                    shift = round(first_sync_at * 1e9)
                    drives[0].on_first_sync = lambda t_ns: rig.start_scenario(t_ns - shift)
                else:
                    rig.start_scenario(clock.now_ns())
                powered.set()
            finally:
                started.set()

        port.schedule(port.now_ns(), power_up)
        if not started.wait(_POWER_UP_TIMEOUT) or not powered.is_set():
            port.close()
            raise VirtualBusInitializationError("the simulated drives failed to power up")
        return rig

    def start_scenario(self, origin_ns: int) -> None:
        """Scenario time 0 is ``origin_ns`` (rig clock): fault, wall and force windows count
        from it. May be called again to move it (the gateway does so when its run starts).

        :param origin_ns: rig clock time, ns (the medium's time for :meth:`build`).
        """
        self.plant.start_scenario(origin_ns)
        for drive in self.drives:
            drive.start_scenario(origin_ns)

    def close(self) -> None:
        """Detach every drive from the bus; idempotent."""
        for close in self._closers:
            close()


def create_medium(
    spec: RigSpec,
    *,
    seed: int = 0,
    name: str = "",
    bitrate: int = DEFAULT_BITRATE,
    frame_timing: Timing = "exact",
    clock: ClockKind = "lockstep",
) -> Medium:
    """A medium carrying the rig's bus faults (``rig.bus_faults``).

    :param spec: the rig.
    :param seed: seed of the bus faults (``scenario.seed``).
    :param name: channel name.
    :param bitrate: bit/s.
    :param frame_timing: frame length model, ``"exact"`` or ``"worst"``.
    :param clock: ``"lockstep"`` or ``"wall"``.
    :raises VirtualBusInitializationError: a bad medium option.
    """
    return Medium(
        bitrate=bitrate,
        frame_timing=frame_timing,
        clock=clock,
        faults=spec.bus_faults,
        seed=seed,
        name=name,
    )
