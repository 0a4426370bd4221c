"""``VirtualBus``: the python-can bus registered as interface ``virtual_bus``.

``can.Bus(interface="virtual_bus", channel=...)``:

- ``channel`` containing ``/`` or ending in ``.sock``: the Unix socket of a broker
  (``python -m virtual_bus serve --socket PATH``), wall clock, across processes;
- any other channel (a name, or a number: python-can's config loader turns ``"1"`` into ``1``)
  names an in-process :class:`~virtual_bus.medium.Medium`. Buses opened with the same name in
  one process share it (a registry: the medium goes away with its last user); received frames
  carry the channel as given. ``medium=`` attaches to an explicit medium instead. Lockstep by
  default; ``clock="wall"`` for a wall-clock medium.

Every receiver gets its own copy of a frame; a bus's frames go out in the order it sent them
(one socket's FIFO), arbitration orders frames of different senders. ``recv`` after
``shutdown`` raises ``CanOperationError``; a ``recv`` waiting in another thread when the bus
shuts down returns ``None`` at the end of its timeout (python-can's ``virtual`` does the same,
so a ``can.Notifier`` stopped after the bus sees no error). ``shutdown`` also stops the
``send_periodic`` tasks started with ``store_task=False``.

In lockstep, ``send`` simulates the frame chain it starts (the frame and what devices send in
reaction) before it returns, and ``recv(timeout)`` returns a queued frame at once, or runs
frames still on the bus, or waits up to ``timeout`` s of wall time for another thread; it never
runs a timer while the bus is quiescent (see :mod:`virtual_bus.medium`).

Only ``send``, ``_recv_internal``, ``shutdown`` and ``_send_periodic_internal`` are implemented
here (STYLE habit 1); filtering, timeouts and the context manager stay in ``can.BusABC``. The one
exception is a fast path of ``recv`` on an in-process medium without filters, which skips
``BusABC.recv``'s retry loop (it has nothing to filter, and the medium already waits out the
timeout); with filters, ``BusABC.recv`` runs.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Sequence
from typing import Any

import can
from can.broadcastmanager import (
    CyclicSendTaskABC,
    LimitedDurationCyclicSendTaskABC,
    ModifiableCyclicTaskABC,
    RestartableCyclicTaskABC,
)

from virtual_bus.broker import BrokerClient
from virtual_bus.channel import is_broker_channel
from virtual_bus.errors import SpecError, VirtualBusInitializationError, VirtualBusOperationError
from virtual_bus.faults import FaultSpec, faults_from_sequence
from virtual_bus.medium import NS_PER_S, ClockKind, Medium, Timer, Timing
from virtual_bus.port import Port

#: python-can's bus logger: ``BusABC.recv`` logs every frame it returns there (level 9).
_CAN_BUS_LOG = logging.getLogger("can.bus")

#: In-process media by channel name, while a bus uses them (the last bus to shut down removes
#: its medium; a plain dict, as the compiled Medium takes no weak references).
_MEDIA: dict[str, Medium] = {}
_MEDIA_LOCK = threading.Lock()


def named_medium(name: str) -> Medium | None:
    """The in-process medium registered under ``name``, if a bus still uses it."""
    with _MEDIA_LOCK:
        medium = _MEDIA.get(name)
        return None if medium is None or medium.closed else medium


def _forget(medium: Medium) -> None:
    """Drop ``medium`` from the registry (it is closed)."""
    with _MEDIA_LOCK:
        if _MEDIA.get(medium.name) is medium:
            del _MEDIA[medium.name]


def _parse_faults(faults: object) -> tuple[FaultSpec, ...]:
    if faults is None:
        return ()
    if isinstance(faults, (list, tuple)) and all(isinstance(f, FaultSpec) for f in faults):
        return tuple(faults)
    try:
        return faults_from_sequence(faults, "faults")
    except SpecError as exc:
        raise VirtualBusInitializationError(str(exc)) from exc


def _medium_name(channel: object) -> str:
    """The registry name of an in-process channel: a non-empty str, or an int (as text)."""
    if isinstance(channel, int) and not isinstance(channel, bool):
        return str(channel)
    if isinstance(channel, str) and channel:
        return channel
    raise VirtualBusInitializationError(
        f"channel must be a non-empty name, a number or a socket path, not {channel!r}")


def _check_options(bitrate: object, timing: object, frame_timing: object, clock: object,
                   seed: object) -> int | None:
    """Validate the medium options before they reach the (compiled) medium.

    :return: the bitrate, from ``bitrate`` or python-can's ``timing`` (a ``can.BitTiming``).
    :raises VirtualBusInitializationError: a bad or conflicting option.
    """
    rate: int | None = None
    if bitrate is not None:
        if isinstance(bitrate, bool) or not isinstance(bitrate, int) or bitrate <= 0:
            raise VirtualBusInitializationError(f"bitrate must be a positive int, not {bitrate!r}")
        rate = bitrate
    if timing is not None:
        if isinstance(timing, can.BitTimingFd):
            raise VirtualBusInitializationError(
                "timing: a CAN FD bit timing (BitTimingFd); the virtual bus carries CAN 2.0 only")
        if not isinstance(timing, can.BitTiming):
            raise VirtualBusInitializationError(
                f"timing must be a can.BitTiming, not {timing!r} (the frame length model is "
                f"frame_timing='exact' or 'worst')")
        if rate is not None and rate != timing.bitrate:
            raise VirtualBusInitializationError(
                f"bitrate={rate} contradicts timing ({timing.bitrate} bit/s)")
        rate = int(timing.bitrate)
    if frame_timing is not None and frame_timing not in ("exact", "worst"):
        raise VirtualBusInitializationError(
            f"frame_timing must be 'exact' or 'worst', not {frame_timing!r}")
    if clock is not None and clock not in ("lockstep", "wall"):
        raise VirtualBusInitializationError(f"clock must be 'lockstep' or 'wall', not {clock!r}")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
        raise VirtualBusInitializationError(f"seed must be an int, not {seed!r}")
    return rate


def _registry_medium(name: str, bitrate: int | None, frame_timing: Timing | None,
                     clock: ClockKind | None, faults: object, seed: int | None) -> Medium:
    with _MEDIA_LOCK:
        medium = _MEDIA.get(name)
        if medium is not None and not medium.closed:
            wanted = {"bitrate": bitrate, "frame_timing": frame_timing, "clock": clock}
            for key, value in wanted.items():
                if value is not None and getattr(medium, key) != value:
                    raise VirtualBusInitializationError(
                        f"channel {name!r} already runs with {key}={getattr(medium, key)!r}, "
                        f"not {value!r}")
            if faults is not None or seed is not None:
                raise VirtualBusInitializationError(
                    f"channel {name!r} exists: faults and seed apply only when it is created")
            return medium
        medium = Medium(bitrate=bitrate or 1_000_000, frame_timing=frame_timing or "exact",
                        clock=clock or "lockstep", faults=_parse_faults(faults),
                        seed=seed or 0, name=name)
        _MEDIA[name] = medium
        return medium


class MediumCyclicSendTask(LimitedDurationCyclicSendTaskABC, ModifiableCyclicTaskABC,
                           RestartableCyclicTaskABC):
    """``send_periodic`` on the medium's clock: each send is a medium timer at an absolute
    time ``start + k·period`` (our stand-in for SocketCAN's kernel BCM; no thread, no drift).

    The first message goes out when the task starts; a send during bus-off is lost, as the
    kernel's would be.
    """

    def __init__(self, port: Port, messages: Sequence[can.Message] | can.Message, period: float,
                 duration: float | None, autostart: bool,
                 modifier_callback: Callable[[can.Message], None] | None) -> None:
        super().__init__(messages, period, duration)
        if self.period_ns <= 0:
            raise ValueError("period must be > 0")
        self._port = port
        self._modifier = modifier_callback
        self._timer: Timer | None = None
        self._index = 0
        self._next_ns = 0
        self._end_ns: int | None = None
        if autostart:
            self.start()

    def start(self) -> None:
        """(Re)start: send the first message now, then every period. Idempotent while running."""
        medium = self._port.medium
        with medium._lock:
            if self._timer is not None:
                return
            now = medium.now_ns()
            self._index = 0
            self._next_ns = now
            self._end_ns = None if self.duration is None else now + round(self.duration * NS_PER_S)
            self._fire()

    def _fire(self) -> None:
        medium = self._port.medium
        if self._port.closed:  # the bus was shut down (a task kept with store_task=False)
            self._timer = None
            return
        if self._end_ns is not None and self._next_ns >= self._end_ns:
            self._timer = None
            return
        msg = self.messages[self._index]
        self._index = (self._index + 1) % len(self.messages)
        if self._modifier is not None:
            self._modifier(msg)
        medium.submit(self._port, msg, False)
        self._next_ns += self.period_ns
        self._timer = medium.schedule(self._next_ns, self._fire)

    def stop(self) -> None:
        """Stop sending; :meth:`start` restarts it."""
        with self._port.medium._lock:
            if self._timer is not None:
                self._timer.cancel()
                self._timer = None


class VirtualBus(can.BusABC):
    """A python-can bus on the virtual CAN medium (in-process) or a broker (Unix socket).

    :param channel: medium name (a str or an int), or a broker's socket path.
    :param can_filters: python-can filters (applied by ``BusABC``).
    :param receive_own_messages: also receive own frames (``is_rx`` false), at their end.
    :param medium: attach to this medium instead of the named one.
    :param bitrate: bit/s of a new named medium (must match an existing one).
    :param timing: python-can's bit timing (``can.BitTiming``): gives the bitrate;
        ``can.BitTimingFd`` is refused (no CAN FD).
    :param frame_timing: frame length model of a new named medium, ``"exact"`` or ``"worst"``.
    :param clock: ``"lockstep"`` or ``"wall"`` (new named medium).
    :param faults: fault specs (objects or mappings, see :mod:`virtual_bus.faults`) of a new
        named medium.
    :param seed: fault seed of a new named medium.
    :raises VirtualBusInitializationError: bad option, conflicting options for an existing
        channel, broker not reachable.
    """

    def __init__(self, channel: Any = "virtual_bus0", can_filters: Any = None,
                 receive_own_messages: bool = False, medium: Medium | None = None,
                 bitrate: int | None = None, timing: object = None,
                 frame_timing: Timing | None = None, clock: ClockKind | None = None,
                 faults: object = None, seed: int | None = None, **kwargs: Any) -> None:
        self._port: Port | None = None
        self._client: BrokerClient | None = None
        self._owns_medium = False
        #: every cyclic task of this bus, also those started with ``store_task=False``.
        self._cyclic: list[CyclicSendTaskABC] = []
        bitrate = _check_options(bitrate, timing, frame_timing, clock, seed)
        if is_broker_channel(channel):
            if medium is not None or faults is not None:
                raise VirtualBusInitializationError(
                    "a broker channel takes no medium or faults (configure the broker instead)")
            self._client = BrokerClient(channel, receive_own=receive_own_messages)
            self.channel_info = f"virtual_bus broker {channel}"
        else:
            if medium is None:
                medium = _registry_medium(_medium_name(channel), bitrate, frame_timing, clock,
                                          faults, seed)
                self._owns_medium = True
            elif faults is not None or seed is not None:
                raise VirtualBusInitializationError(
                    "faults and seed belong to the Medium when medium= is given")
            try:
                self._port = Port(medium, name=str(channel), receive_own=receive_own_messages,
                                  strict=True, fifo=True, channel=channel)
            except VirtualBusOperationError as exc:
                raise VirtualBusInitializationError(str(exc)) from exc
            self.channel_info = (f"virtual_bus medium {medium.name or channel!r} "
                                 f"({medium.bitrate} bit/s, {medium.clock})")
        self.channel = channel
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)

    @property
    def medium(self) -> Medium | None:
        """The in-process medium (``None`` on a broker channel)."""
        return self._port.medium if self._port is not None else None

    @property
    def state(self) -> can.BusState:
        """``BusState.ERROR`` while the bus is off, else ``BusState.ACTIVE``."""
        if self._port is not None:
            off = self._port.medium.bus_off
        else:
            assert self._client is not None
            off = self._client.bus_off
        return can.BusState.ERROR if off else can.BusState.ACTIVE

    @state.setter
    def state(self, new_state: can.BusState) -> None:
        raise NotImplementedError("the virtual bus state follows its faults")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Transmit ``msg`` (it is copied; the caller may reuse it). RT-safe in-process.

        :raises VirtualBusOperationError: bus shut down, bus-off, bad frame, broker gone.
        """
        port = self._port
        if port is not None:
            if port.closed:
                raise VirtualBusOperationError(f"port {port.name!r} is closed")
            port.medium.submit(port, msg, True)
        else:
            assert self._client is not None
            self._client.send(msg)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """Next frame, or ``None`` after ``timeout`` s (``can.BusABC.recv`` semantics).

        Without filters this reads the medium (in-process, RT-safe) or the broker connection
        directly; with filters it is ``BusABC.recv``.

        :raises VirtualBusOperationError: bus shut down, broker gone.
        """
        if self._is_shutdown:
            raise VirtualBusOperationError("bus is shut down")
        if self._filters is not None:
            return super().recv(timeout)
        port = self._port
        if port is not None:
            msg = port.medium.run_frames(port, timeout)
        else:
            assert self._client is not None
            msg = self._client.recv(timeout)
        if msg is not None and _CAN_BUS_LOG.isEnabledFor(self.RECV_LOGGING_LEVEL):
            _CAN_BUS_LOG.log(self.RECV_LOGGING_LEVEL, "Received: %s", msg)
        return msg

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        port = self._port
        if port is not None:
            return port.medium.run_frames(port, timeout), False
        assert self._client is not None
        return self._client.recv(timeout), False

    def _send_periodic_internal(
            self, msgs: Sequence[can.Message] | can.Message, period: float,
            duration: float | None = None, autostart: bool = True,
            modifier_callback: Callable[[can.Message], None] | None = None,
    ) -> CyclicSendTaskABC:
        task: CyclicSendTaskABC
        if self._port is None:
            task = super()._send_periodic_internal(msgs, period, duration, autostart,
                                                   modifier_callback)
        else:
            task = MediumCyclicSendTask(self._port, msgs, period, duration, autostart,
                                        modifier_callback)
        self._cyclic.append(task)
        return task

    def shutdown(self) -> None:
        """Detach from the medium / close the broker connection; idempotent."""
        if self._is_shutdown:
            return
        super().shutdown()
        for task in self._cyclic:  # a SocketCAN bus's BCM tasks end with its socket, too
            task.stop()
        self._cyclic.clear()
        port = self._port
        if port is not None:
            port.close()
            medium = port.medium
            if self._owns_medium and medium.port_count == 0:
                medium.close()
                _forget(medium)
        if self._client is not None:
            self._client.close()
