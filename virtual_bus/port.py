"""The device side of the virtual bus: one API over a :class:`Medium` or over any python-can bus.

A simulated device (a drive, a test master) needs four things from "its" CAN controller:
``send(msg)``, ``now_ns()``, ``schedule(t_ns, callback) -> Timer`` (``Timer.cancel()``) and an
``on_frame`` attribute (a ``Callable[[can.Message], None]``, assignable at any time).

- :class:`Port` gives them on a :class:`~virtual_bus.medium.Medium` (lockstep or wall clock):
  ``on_frame`` is called synchronously at the frame's end time, timers run in medium time order.
- :class:`BusPort` gives them over any python-can bus (the broker's client, a real vcan/can0) on
  the wall clock: a receive thread and a timer thread, callbacks serialised by one lock, so the
  same device code runs behind the broker.
"""

from __future__ import annotations

import heapq
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import can

from virtual_bus.errors import VirtualBusOperationError
from virtual_bus.medium import Timer

if TYPE_CHECKING:
    from virtual_bus.medium import Medium

LOG = logging.getLogger(__name__)

FrameCallback = Callable[[can.Message], None]


class Port:
    """A device's attachment to a medium.

    Frames from other ports are handed to ``on_frame(msg)`` at their end time (the message is
    shared with the other callbacks: treat it as read-only, copy what you keep). With
    ``on_frame`` ``None`` they queue in :attr:`queue` for :meth:`recv`, each queueing port its
    own copy (this is how ``VirtualBus`` receives). ``on_frame`` may be assigned after
    construction.

    :param medium: the medium to attach to.
    :param on_frame: frame callback, called with the medium lock held; may send and schedule.
    :param name: for logs and errors.
    :param receive_own: also receive the port's own frames (``is_rx=False``).
    :param strict: ``send`` raises during bus-off (python-can semantics) instead of the frame
        being lost silently (device semantics).
    :param fifo: the port's frames go out in the order it sent them, one at a time (a
        SocketCAN socket's transmit queue); arbitration orders only frames of different
        senders. Without it every frame of the port contends on its own (a controller's
        transmit mailboxes: lowest id first).
    :param channel: what queued frames carry as ``Message.channel`` (default: the medium's
        name).
    :raises VirtualBusOperationError: if the medium is closed.
    """

    def __init__(self, medium: Medium, on_frame: FrameCallback | None = None, *, name: str = "",
                 receive_own: bool = False, strict: bool = False, fifo: bool = False,
                 channel: object = None) -> None:
        self.medium = medium
        self.on_frame = on_frame
        self.name = name
        self.receive_own = receive_own
        self.strict = strict
        self.fifo = fifo
        self.channel: object = medium.name if channel is None else channel
        self.queue: deque[can.Message] = deque()
        #: ``fifo``: a frame of this port is in arbitration or on the bus; the ones behind it.
        self.tx_active = False
        self.tx_backlog: deque[Any] = deque()
        self.closed = False
        medium._attach(self)

    def send(self, msg: can.Message, sent_ns: int = 0) -> None:
        """Submit ``msg`` for arbitration now (copied once; the caller may reuse it). RT-safe.

        :param sent_ns: wall clock: when the device sent it, ``time.monotonic_ns()`` (a
            broker's client); it enters arbitration then (:meth:`Medium.submit`). 0: now.
        :raises VirtualBusOperationError: bad frame, port closed, bus-off with ``strict``.
        """
        if self.closed:
            raise VirtualBusOperationError(f"port {self.name!r} is closed")
        self.medium.submit(self, msg, self.strict, sent_ns)

    def now_ns(self) -> int:
        """The device's time: :meth:`Medium.device_now_ns`, ns. RT-safe."""
        return self.medium.device_now_ns()

    def schedule(self, t_ns: int, callback: Callable[[], None]) -> Timer:
        """Call ``callback()`` at medium time ``t_ns`` (with the medium lock held).

        :return: a handle whose ``cancel()`` keeps the callback from running.
        :raises VirtualBusOperationError: if the medium is closed.
        """
        return self.medium.schedule(t_ns, callback)

    def recv(self, timeout: float | None) -> can.Message | None:
        """Next queued frame (queueing ports only); see :meth:`Medium.run_frames`.

        :param timeout: wall-clock s to wait; ``None`` forever, 0 no wait.
        :raises VirtualBusOperationError: if the port or the medium is closed.
        """
        return self.medium.run_frames(self, timeout)

    def close(self) -> None:
        """Detach from the medium (frames still queued for :meth:`recv` are dropped); idempotent."""
        if not self.closed:
            self.closed = True
            self.medium._detach(self)


class BusPort:
    """The :class:`Port` API over any python-can bus, on the wall clock (``time.monotonic_ns``).

    A receive thread hands frames to ``on_frame``; a timer thread runs scheduled callbacks; both
    hold one dispatch lock, so a device sees its callbacks one at a time. Frames arriving while
    ``on_frame`` is ``None`` are discarded (the device is not listening yet). The bus stays
    owned by the caller: :meth:`close` stops the threads, not the bus.

    :param bus: any python-can bus.
    :param on_frame: frame callback (may be assigned later).
    :param name: thread names and logs.
    :param poll: receive timeout of the receive thread, s (bounds the :meth:`close` latency).
    """

    def __init__(self, bus: can.BusABC, on_frame: FrameCallback | None = None, *,
                 name: str = "busport", poll: float = 0.05) -> None:
        self.bus = bus
        self.on_frame = on_frame
        self.name = name
        self.callback_errors = 0
        self.lost_frames = 0
        self._poll = poll
        self._dispatch = threading.RLock()
        self._timer_cond = threading.Condition()
        self._timers: list[tuple[int, int, Timer]] = []
        self._seq = 0
        self._closed = threading.Event()
        self._rx = threading.Thread(target=self._rx_loop, name=f"{name}-rx", daemon=True)
        self._tm = threading.Thread(target=self._timer_loop, name=f"{name}-timers", daemon=True)
        self._rx.start()
        self._tm.start()

    def send(self, msg: can.Message) -> None:
        """Send on the bus; a send the bus refuses (bus-off, full queue) loses the frame, as a
        device's controller would, and is counted in :attr:`lost_frames`."""
        try:
            self.bus.send(msg)
        except can.CanOperationError as exc:
            self.lost_frames += 1
            LOG.debug("%s: frame 0x%X lost: %s", self.name, msg.arbitration_id, exc)

    def now_ns(self) -> int:
        """``time.monotonic_ns()``. RT-safe."""
        return time.monotonic_ns()

    def schedule(self, t_ns: int, callback: Callable[[], None]) -> Timer:
        """Call ``callback()`` at monotonic time ``t_ns`` on the timer thread.

        :raises VirtualBusOperationError: after :meth:`close`.
        """
        if self._closed.is_set():
            raise VirtualBusOperationError(f"{self.name} is closed")
        timer = Timer(t_ns, callback)
        with self._timer_cond:
            self._seq += 1
            heapq.heappush(self._timers, (t_ns, self._seq, timer))
            self._timer_cond.notify()
        return timer

    def _run(self, callback: Callable[..., None], *args: object) -> None:
        with self._dispatch:
            try:
                callback(*args)
            except Exception:
                self.callback_errors += 1
                LOG.exception("%s: device callback failed", self.name)

    @property
    def receiving(self) -> bool:
        """The receive thread runs: False once the bus failed (e.g. the broker went away)."""
        return self._rx.is_alive()

    def _rx_loop(self) -> None:
        while not self._closed.is_set():
            try:
                msg = self.bus.recv(self._poll)
            except can.CanError:
                if self._closed.is_set():
                    return
                LOG.exception("%s: receive failed; receive thread stops", self.name)
                return
            callback = self.on_frame
            if msg is not None and callback is not None:
                self._run(callback, msg)

    def _timer_loop(self) -> None:
        timers = self._timers
        cond = self._timer_cond
        while not self._closed.is_set():
            with cond:
                timer = self._due_timer(timers, cond)
            if timer is not None and not timer.cancelled and not self._closed.is_set():
                self._run(timer.callback)

    @staticmethod
    def _due_timer(timers: list[tuple[int, int, Timer]], cond: threading.Condition) -> Timer | None:
        """The first timer if it is due, else wait (under ``cond``) until it may be."""
        now = time.monotonic_ns()
        if not timers:
            cond.wait()
            return None
        if timers[0][0] > now:
            cond.wait((timers[0][0] - now) / 1e9)
            return None
        return heapq.heappop(timers)[2]

    def close(self) -> None:
        """Stop both threads (waits for them); idempotent."""
        self._closed.set()
        with self._timer_cond:
            self._timer_cond.notify_all()
        for thread in (self._rx, self._tm):
            if thread is not threading.current_thread():
                thread.join(timeout=5.0)
