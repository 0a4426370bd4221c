"""One CAN segment: bit timing, arbitration, delivery, bus load and faults on one clock.

The :class:`Medium` is the single bus model behind both ways the virtual bus runs:

- **lockstep** (default): a simulated clock in integer ns that moves only when someone calls
  :meth:`Medium.advance_to` (the gateway's ``SimulatedClock.sleep_until``) or when a receive in
  that thread returns a frame (to that frame's end time, :meth:`Medium.run_frames`);
- **wall**: the same event processing driven by a thread that sleeps to the next event on
  ``time.monotonic_ns()``; receive timestamps are epoch seconds, as SocketCAN gives them.

Events (frame transmissions, arbitration, timers) are processed strictly in ``(time, sequence
number)`` order. In lockstep, a send from outside a medium callback simulates the frame chain
it starts (the frame, the frames devices send in reaction, timers that fall before a frame's
end) until the bus is quiescent before it returns, without moving the clock; a timer with the
bus quiescent runs only in :meth:`Medium.advance_to`. So every send happens in a state that
does not depend on which thread processed what, and a lockstep run is deterministic even with
canopen's notifier thread receiving. One consequence: successive sends of one thread go out in
order (like SocketCAN's FIFO transmit queue); frames that devices send at the same instant, or
that wait for a busy bus, are arbitrated (lowest id first). A ``fifo`` port (a python-can bus,
a broker client) has one frame at a time in arbitration, the others wait behind it in send
order on either clock: arbitration orders only frames of different senders.

Devices attach as :class:`virtual_bus.port.Port` objects. Everything is guarded by one
re-entrant lock: port callbacks run synchronously (under the lock) at a frame's end time and
may send frames or schedule timers; they must not wait for another thread.
"""

from __future__ import annotations

import functools
import heapq
import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, Final, Literal

import can

from virtual_bus.bus_load import NS_PER_S, LoadMeter, LoadReport
from virtual_bus.errors import VirtualBusInitializationError, VirtualBusOperationError
from virtual_bus.faults import FaultInjector, FaultSpec, error_frame
from virtual_bus.frame_timing import (
    ERROR_FRAME_BITS,
    ExactTiming,
    arbitration_key,
    worst_frame_bits,
)

if TYPE_CHECKING:
    from virtual_bus.port import Port

LOG = logging.getLogger(__name__)

Timing = Literal["exact", "worst"]
ClockKind = Literal["lockstep", "wall"]

DEFAULT_BITRATE: Final = 1_000_000

# How far (simulated ns) one send may run frame chains before it returns.
SETTLE_HORIZON_NS: Final = 10_000_000
#: A frame handed to a wall-clock medium with its sender's send time enters arbitration at
#: most this long before it was handed over, ns (:meth:`Medium.submit`): a broker held up for
#: up to this long replays that stretch of the bus as it would have run; one held up longer
#: does not rewrite more of the bus's past.
MAX_BACKDATE_NS: Final = 10_000_000


class Timer:
    """A scheduled callback on a medium; :meth:`cancel` it to keep it from running."""

    __slots__ = ("callback", "cancelled", "t_ns")

    def __init__(self, t_ns: int, callback: Callable[[], None]) -> None:
        self.t_ns = t_ns
        self.callback = callback
        self.cancelled = False

    def cancel(self) -> None:
        """Do not run the callback (no effect once it ran). RT-safe."""
        self.cancelled = True


class _Frame:
    """A frame on its way: the shared copy receivers get, and its bus bookkeeping."""

    __slots__ = ("aborted", "babble", "corrupt", "duration_ns", "key", "msg", "sender", "start_ns")

    def __init__(self, msg: can.Message, sender: Port | None, duration_ns: int, key: int) -> None:
        self.msg = msg
        self.sender = sender
        self.duration_ns = duration_ns
        self.key = key
        self.start_ns = 0
        self.corrupt = False
        self.aborted = False
        self.babble = False


# Event kinds; the ones below _TIMER are "frame events" that run_frames may process.
_ARBITRATE: Final = 0
_FRAME_END: Final = 1
_DELAYED: Final = 2
_TIMER: Final = 3


#: A ``can.Message`` without running its constructor (the caller sets every slot).
_new_message: Final = functools.partial(can.Message.__new__, can.Message)


def _copy_message(msg: can.Message, channel: Any) -> can.Message:
    """A receiver's own copy of a frame, data as a bytearray (the timestamp is set by the
    caller). ``is_fd`` is kept so that :meth:`Medium.submit` refuses a copied FD frame."""
    out = _new_message()
    out.timestamp = 0.0
    out.arbitration_id = msg.arbitration_id
    out.is_extended_id = msg.is_extended_id
    out.is_remote_frame = msg.is_remote_frame
    out.is_error_frame = False
    out.channel = channel
    out.dlc = msg.dlc
    out.data = bytearray() if msg.is_remote_frame else bytearray(msg.data)
    out.is_fd = msg.is_fd
    out.is_rx = True
    out.bitrate_switch = False
    out.error_state_indicator = False
    return out


class Medium:
    """One CAN segment on a simulated (lockstep) or wall clock.

    :param bitrate: bit/s, > 0.
    :param frame_timing: ``"exact"`` (stuff bits counted from the frame's bits) or ``"worst"``
        (55 + 10n / 80 + 10n).
    :param clock: ``"lockstep"`` (time moves only in :meth:`advance_to` / :meth:`run_frames`)
        or ``"wall"`` (a thread on ``time.monotonic_ns()``).
    :param faults: fault specifications (:mod:`virtual_bus.faults`).
    :param seed: seed of the medium's own ``random.Random`` used by the faults.
    :param name: channel name; receivers see it as ``Message.channel``.
    :param history_seconds: seconds of per-second load statistics kept.
    :raises VirtualBusInitializationError: on a bad parameter.
    """

    def __init__(self, *, bitrate: int = DEFAULT_BITRATE, frame_timing: Timing = "exact",
                 clock: ClockKind = "lockstep", faults: Sequence[FaultSpec] = (), seed: int = 0,
                 name: str = "", history_seconds: int = 3600) -> None:
        if isinstance(bitrate, bool) or not isinstance(bitrate, int) or bitrate <= 0:
            raise VirtualBusInitializationError(f"bitrate must be a positive int, not {bitrate!r}")
        if frame_timing not in ("exact", "worst"):
            raise VirtualBusInitializationError(
                f"frame_timing must be exact or worst, not {frame_timing!r}")
        if clock not in ("lockstep", "wall"):
            raise VirtualBusInitializationError(f"clock must be lockstep or wall, not {clock!r}")
        if history_seconds < 1:
            raise VirtualBusInitializationError("history_seconds must be >= 1")
        self.bitrate = bitrate
        self.frame_timing: Timing = frame_timing
        self.clock: ClockKind = clock
        self.name = name
        self._lock = threading.RLock()
        self._rx_cond = threading.Condition(self._lock)
        self._loop_cond = threading.Condition(self._lock)
        self._rx_waiters = 0
        self._events: list[tuple[int, int, int, Any]] = []
        self._pending: list[tuple[int, int, _Frame]] = []
        self._seq = 0
        self._busy = False
        self._arb_scheduled = False
        self._in_flight: _Frame | None = None
        self._receivers: list[Port] = []
        self._closed = False
        self.bus_off = False
        self.callback_errors = 0
        self._exact = ExactTiming()
        self._wall = clock == "wall"
        self._now = time.monotonic_ns() if self._wall else 0
        self._clock = self._now  # lockstep: the time others see (see now_ns)
        self._epoch_offset_ns = time.time_ns() - self._now if self._wall else 0
        self.origin_ns = self._now
        self._meter = LoadMeter(self._now, history_seconds)
        self._depth = 0  # > 0 while an event is dispatched: callbacks' sends must not settle
        self._dispatcher = 0  # the thread dispatching (only one can: the lock is held)
        self._delayed = 0
        self._owner = threading.get_ident()
        self._hold = False
        self._faults = FaultInjector(self, faults, seed) if faults else None
        self._wall_thread: threading.Thread | None = None
        self._external_wake: Callable[[], None] | None = None  # see drive_externally()
        if self._wall:
            self._wall_thread = threading.Thread(target=self._wall_loop, name=f"medium-{name}",
                                            daemon=True)
            self._wall_thread.start()

    # -- clock ---------------------------------------------------------------------------------

    def now_ns(self) -> int:
        """Current medium time, ns. RT-safe.

        Lockstep: inside a medium callback, the time of the event being processed; elsewhere
        the clock, which moves only in the clock's thread (the one that last called
        :meth:`advance_to`, or created the medium): in :meth:`advance_to`; when a receive
        returns a frame (to its end time); when a send finds the bus simulated beyond the
        clock (to the time the frame enters arbitration). The frame chain a send starts is
        simulated at once without moving the clock. Wall mode: inside a medium callback, the
        time of the event being processed too (a medium run late, by a broker that fell
        behind, replays its events at their own times: a device's reply and its timers follow
        the event, not the moment it was run); elsewhere ``time.monotonic_ns()``.
        """
        if self._in_callback():
            return self._now
        if self._wall:
            return time.monotonic_ns()
        return self._clock

    def _in_callback(self) -> bool:
        """The calling thread is inside a callback of an event this medium is processing."""
        return self._depth > 0 and threading.get_ident() == self._dispatcher

    @property
    def event_time_ns(self) -> int:
        """Time of the event being processed, or of the last one processed, ns."""
        return self._now

    def device_now_ns(self) -> int:
        """Time as a device on the bus sees it, ns (:meth:`Port.now_ns`). RT-safe.

        Lockstep: the time up to which the bus has been simulated, which may be ahead of the
        clock after a send; device callbacks have run up to it, so a device never sees time go
        back. Wall mode: in a medium callback, the time of its event (see :meth:`now_ns`);
        elsewhere ``time.monotonic_ns()``.
        """
        if self._wall and not self._in_callback():
            return time.monotonic_ns()
        return self._now

    def advance_to(self, t_ns: int) -> None:
        """Lockstep: process every frame and timer event up to and including ``t_ns``.

        A target at or before the clock is a no-op (time never goes back). Frames still on the
        bus at ``t_ns`` complete later (in a send or a receive of the calling thread); until
        then, receivers in other threads do not process them, so the order of events cannot
        depend on thread timing.

        :param t_ns: simulated time to reach, ns.
        :raises VirtualBusOperationError: on a wall-clock medium or a closed one.
        """
        if self._wall:
            raise VirtualBusOperationError("advance_to() needs a lockstep medium")
        with self._lock:
            self._check_open()
            self._owner = threading.get_ident()
            if t_ns <= self._clock:
                return
            self._clock = t_ns
            if t_ns <= self._now:  # a send already simulated the bus this far
                return
            self._run_events(t_ns, frames_only=False)
            self._now = t_ns
            self._hold = self._frames_active()
            if self._rx_waiters:
                self._rx_cond.notify_all()

    def _frames_active(self) -> bool:
        return self._busy or bool(self._pending) or self._delayed > 0

    def _next_event(self, limit_ns: float, frames_only: bool) -> tuple[int, int, int, Any] | None:
        """Pop the next event to dispatch in ``(time, sequence)`` order, or None (lockstep and
        wall alike).

        None once the next event lies beyond ``limit_ns``. ``frames_only`` (a frame chain):
        while a frame is pending, delayed or on the bus, timers count like any event (the
        frame's end lies ahead and time must reach it); with the bus quiescent a timer is never
        due (that would be a jump in time; cancelled timers on top are dropped), and the chain
        has ended: :attr:`_hold` is released.
        """
        events = self._events
        while events:
            top = events[0]
            if frames_only and top[2] == _TIMER:
                if top[3].cancelled:
                    heapq.heappop(events)
                    continue
                if not self._frames_active():
                    break
            if top[0] > limit_ns:
                return None
            return heapq.heappop(events)
        if frames_only:
            self._hold = False
        return None

    def _run_events(self, limit_ns: float, frames_only: bool) -> None:
        """Dispatch events up to ``limit_ns`` (see :meth:`_next_event`)."""
        while (event := self._next_event(limit_ns, frames_only)) is not None:
            t_ns, _seq, kind, payload = event
            self._dispatch(t_ns, kind, payload)

    def _step_frames(self, limit_ns: float) -> bool:
        """Process the next event of a frame chain; False once the bus is quiescent."""
        event = self._next_event(limit_ns, True)
        if event is None:
            return False
        t_ns, _seq, kind, payload = event
        self._dispatch(t_ns, kind, payload)
        return True

    def run_frames(self, port: Port, timeout: float | None) -> can.Message | None:
        """Next frame queued for ``port``, advancing a lockstep medium through frame chains only.

        Lockstep: while frames are pending or on the bus, processes events in time order
        (transmissions completing, the frames devices send in reaction, timers that fall before
        a frame's end) until ``port`` has a frame; once the bus is quiescent it never runs a
        timer (simulated time does not jump). Then it waits on the wall clock up to
        ``timeout`` s for another thread to send or advance. In the clock's thread (the one
        that last called :meth:`advance_to`, or created the medium) the clock moves to the end
        of the frame returned, if that is later; a receive in another thread (canopen's
        notifier) leaves the clock alone, so what the clock's thread reads cannot depend on
        thread timing. Wall mode: waits.

        :param port: a queueing port of this medium.
        :param timeout: wall-clock seconds to wait; ``None`` waits forever, 0 does not wait.
        A receive waiting when the port or the medium closes returns ``None`` at the end of its
        ``timeout`` (at once without one), as python-can's ``virtual`` interface does: a
        ``can.Notifier`` stopped after its bus is shut down then sees no error.

        :return: the frame, or ``None`` on timeout.
        :raises VirtualBusOperationError: if the port or the medium is closed when called.
        """
        deadline = None if timeout is None else time.monotonic() + timeout
        queue = port.queue
        with self._lock:
            if port.closed or self._closed:
                raise VirtualBusOperationError(f"port {port.name!r} is closed")
            while True:
                if port.closed or self._closed:
                    if deadline is None:
                        return None
                    remaining = deadline - time.monotonic()
                    if remaining <= 0:
                        return None
                    self._rx_cond.wait(remaining)
                    continue
                if queue:
                    msg = queue.popleft()
                    if not self._wall and threading.get_ident() == self._owner:
                        end = round(msg.timestamp * NS_PER_S)
                        if end > self._clock:
                            self._clock = end
                    return msg
                if (not self._wall and (not self._hold or threading.get_ident() == self._owner)
                        and self._step_frames(math.inf)):
                    continue
                if deadline is None:
                    remaining = None
                else:
                    remaining = deadline - time.monotonic()
                    if remaining <= 0:
                        return None
                self._rx_waiters += 1
                try:
                    self._rx_cond.wait(remaining)
                finally:
                    self._rx_waiters -= 1

    # -- attachment ----------------------------------------------------------------------------

    def _attach(self, port: Port) -> None:
        with self._lock:
            self._check_open()
            self._receivers = [*self._receivers, port]

    def _detach(self, port: Port) -> None:
        with self._lock:
            self._receivers = [p for p in self._receivers if p is not port]
            port.queue.clear()
            self._rx_cond.notify_all()

    @property
    def port_count(self) -> int:
        """Number of attached ports."""
        return len(self._receivers)

    # -- scheduling ----------------------------------------------------------------------------

    def _push(self, t_ns: int, kind: int, payload: Any) -> None:
        self._seq += 1
        heapq.heappush(self._events, (t_ns, self._seq, kind, payload))

    def schedule(self, t_ns: int, callback: Callable[[], None]) -> Timer:
        """Run ``callback()`` at medium time ``t_ns``; a time the medium has already simulated
        (before :attr:`event_time_ns`) means "as soon as possible", in order.

        :param t_ns: medium time, ns.
        :param callback: called with the medium lock held; may send and schedule.
        :return: a handle to cancel it.
        :raises VirtualBusOperationError: on a closed medium.
        """
        with self._lock:
            self._check_open()
            timer = Timer(max(t_ns, self._now), callback)
            self._push(timer.t_ns, _TIMER, timer)
            if self._wall:
                self._wake_loop()
            return timer

    # -- transmission --------------------------------------------------------------------------

    def frame_bits(self, msg: can.Message) -> int:
        """Bit times ``msg`` occupies the bus with this medium's timing option.

        :raises VirtualBusOperationError: for a CAN FD frame or a dlc above 8.
        """
        if msg.is_fd or msg.dlc > 8 or len(msg.data) > 8:
            raise VirtualBusOperationError("only CAN 2.0 frames with dlc 0..8 are supported")
        remote = msg.is_remote_frame
        if self.frame_timing == "worst":
            return worst_frame_bits(msg.is_extended_id, remote, 0 if remote else len(msg.data))
        return self._exact.bits(msg.arbitration_id, msg.is_extended_id, remote, msg.dlc,
                                b"" if remote else msg.data)

    def frame_time_ns(self, msg: can.Message) -> int:
        """Time ``msg`` occupies the bus, ns (interframe space included)."""
        return self.frame_bits(msg) * NS_PER_S // self.bitrate

    def submit(self, sender: Port | None, msg: can.Message, strict: bool,
               sent_ns: int = 0) -> None:
        """Queue ``msg`` for arbitration at the current medium time.

        Wall clock: ``sent_ns`` (``time.monotonic_ns()`` of the sender's send, 0: now) is
        when the frame reached the sender's controller; it enters arbitration then rather
        than when it was handed to the medium (a broker reads a client's frame some µs after
        the client sent it): never before the last event the medium handled, never more
        than :data:`MAX_BACKDATE_NS` ago, never in the future; in order with the events due
        before that time that the medium has not run yet. A frame sent from a medium
        callback (a device's reply) enters at the event's time.

        Lockstep, called from outside a medium callback: the frame chain it starts is then
        simulated at once (see :meth:`_settle`) without moving the clock, so the next send of
        the caller happens in a state that does not depend on which thread processed what.

        :param sender: the sending port (it does not receive the frame unless it asked to).
        :param msg: the frame; copied once, so the caller may reuse it.
        :param strict: raise during bus-off (python-can ``send``) instead of losing the frame.
        :raises VirtualBusOperationError: bad frame (id range, dlc, FD), bus-off (``strict``),
            closed medium.
        """
        arbitration_id = msg.arbitration_id
        extended = msg.is_extended_id
        if (not 0 <= arbitration_id <= (0x1FFFFFFF if extended else 0x7FF)
                or msg.is_error_frame):
            raise VirtualBusOperationError(
                f"cannot send id 0x{arbitration_id:X} (extended={extended}, "
                f"error frame={msg.is_error_frame})")
        copy = _copy_message(msg, self.name)
        frame = _Frame(copy, sender, self.frame_time_ns(copy),  # raises for FD, a dlc above 8
                       arbitration_key(arbitration_id, extended, msg.is_remote_frame))
        with self._lock:
            if self._closed:
                raise VirtualBusOperationError(f"medium {self.name!r} is closed")
            if self.bus_off:
                if strict:
                    raise VirtualBusOperationError(f"bus {self.name!r} is bus-off")
                self._meter.lost_frames += 1
                return
            ahead = False  # wall: the frame's time lies after the last event handled
            if not self._wall or self._in_callback():
                now = self._now  # lockstep, or a device answering an event: at the event's time
            else:
                now = time.monotonic_ns()
                if sent_ns and sent_ns < now:
                    now = max(sent_ns, now - MAX_BACKDATE_NS)
                ahead = now > self._now
                now = max(now, self._now)
            if not self._depth and self._clock < now and threading.get_ident() == self._owner:
                self._clock = now  # the frame cannot go out before the bus activity simulated
            delay: int | None = 0
            if self._faults is not None:
                delay = self._faults.on_submit(frame, now)
            if delay is None:
                self._meter.lost_frames += 1
                return
            if delay > 0 or ahead:
                # At its time, in order with the events due before it (a broker that fell
                # behind reads a frame after events that came later on the bus).
                self._delayed += 1
                self._push(now + delay, _DELAYED, frame)
            elif (not self._busy and not self._pending and not self._depth and not self._wall
                  and not (self._events and self._events[0][0] <= now)
                  and not (sender is not None and sender.tx_active)):
                # Nothing else can compete at this instant: the frame starts at once.
                if sender is not None and sender.fifo:
                    sender.tx_active = True
                self._start(frame, now)
            else:
                self._enqueue(frame, now)
            if self._wall:
                self._wake_loop()
            elif not self._depth:
                self._settle()

    def _settle(self) -> None:
        """Lockstep: run the frame chains until the bus is quiescent, at most
        :data:`SETTLE_HORIZON_NS` of simulated time (a babbling node never lets it rest)."""
        self._run_events(self._now + SETTLE_HORIZON_NS, frames_only=True)
        if self._rx_waiters:
            self._rx_cond.notify_all()

    def _enqueue(self, frame: _Frame, now: int) -> None:
        """The frame enters arbitration at ``now``, or waits behind its ``fifo`` sender's."""
        sender = frame.sender
        if sender is not None and sender.fifo:
            if sender.tx_active:
                sender.tx_backlog.append(frame)
                return
            sender.tx_active = True
        self._contend(frame, now)

    def _contend(self, frame: _Frame, now: int) -> None:
        self._seq += 1
        heapq.heappush(self._pending, (frame.key, self._seq, frame))
        if not self._busy and not self._arb_scheduled:
            self._arb_scheduled = True
            self._push(now, _ARBITRATE, None)

    def _dispatch(self, t_ns: int, kind: int, payload: Any) -> None:
        """Process one event at its time ``t_ns`` (the one place events are handled)."""
        self._now = t_ns
        if not self._depth:
            self._dispatcher = threading.get_ident()
        self._depth += 1
        try:
            if kind == _FRAME_END:
                self._end_frame(payload, t_ns)
            elif kind == _ARBITRATE:
                self._arb_scheduled = False
                if not self._busy and self._pending:
                    self._start(heapq.heappop(self._pending)[2], t_ns)
            elif kind == _DELAYED:
                self._dispatch_delayed(payload, t_ns)
            elif not payload.cancelled:
                self._call(payload.callback)
        finally:
            self._depth -= 1

    def _dispatch_delayed(self, frame: _Frame, t_ns: int) -> None:
        """A frame the faults held back enters arbitration now (or is lost in bus-off)."""
        self._now = t_ns
        self._delayed -= 1
        if self.bus_off:
            self._meter.lost_frames += 1
        else:
            self._enqueue(frame, t_ns)

    def _start(self, frame: _Frame, t_ns: int) -> None:
        """The frame wins the bus at ``t_ns``."""
        frame.start_ns = t_ns
        self._busy = True
        self._in_flight = frame
        duration = frame.duration_ns
        if frame.corrupt:
            duration += ERROR_FRAME_BITS * NS_PER_S // self.bitrate
        self._seq += 1
        heapq.heappush(self._events, (t_ns + duration, self._seq, _FRAME_END, frame))

    def _end_frame(self, frame: _Frame, t_ns: int) -> None:
        self._busy = False
        self._in_flight = None
        sender = frame.sender
        if sender is not None and sender.fifo:
            # The next frame of a fifo sender enters arbitration when its previous one ends.
            if sender.tx_backlog:
                self._contend(sender.tx_backlog.popleft(), t_ns)
            else:
                sender.tx_active = False
        if frame.aborted:
            self._meter.lost_frames += 1
        else:
            self._meter.add_frame(frame.start_ns, t_ns, frame.corrupt)
            if frame.corrupt:
                self.deliver_error(error_frame("crc"), t_ns)
            else:
                # Delivery to every receiver but the sender (the per-frame path).
                msg = frame.msg
                msg.timestamp = (t_ns + self._epoch_offset_ns) / NS_PER_S
                for port in self._receivers:
                    if port is sender:
                        if port.receive_own:
                            self._hand_own(port, msg)
                        continue
                    callback = port.on_frame
                    if callback is None:
                        own = _copy_message(msg, port.channel)
                        own.timestamp = msg.timestamp
                        port.queue.append(own)
                    else:
                        try:
                            callback(msg)
                        except Exception:
                            self._callback_failed()
                if self._rx_waiters:
                    self._rx_cond.notify_all()
            if frame.babble and self._faults is not None:
                self._faults.babble_ended(frame, t_ns)
        if self._pending and not self._arb_scheduled:
            self._arb_scheduled = True
            self._push(t_ns, _ARBITRATE, None)

    def _hand_own(self, port: Port, msg: can.Message) -> None:
        """The sender's own copy of its frame (``receive_own``): ``is_rx`` false."""
        own = _copy_message(msg, port.channel)
        own.timestamp = msg.timestamp
        own.is_rx = False
        callback = port.on_frame
        if callback is None:
            port.queue.append(own)
        else:
            self._call(callback, own)

    def _hand(self, port: Port, msg: can.Message) -> None:
        """``msg`` to one port: a queueing port gets its own copy, a callback the frame."""
        callback = port.on_frame
        if callback is None:
            own = _copy_message(msg, port.channel)
            own.timestamp = msg.timestamp
            own.is_rx = msg.is_rx
            own.is_error_frame = msg.is_error_frame
            port.queue.append(own)
        else:
            self._call(callback, msg)

    def _call(self, callback: Callable[..., None], *args: Any) -> None:
        try:
            callback(*args)
        except Exception:
            self._callback_failed()

    def _callback_failed(self) -> None:
        # A broken device must not take the bus down; the traceback is kept in the log.
        self.callback_errors += 1
        LOG.exception("virtual bus %r: device callback failed", self.name)

    def deliver_error(self, msg: can.Message, t_ns: int) -> None:
        """Hand an error frame (SocketCAN conventions) to every attached port at ``t_ns``."""
        msg.timestamp = (t_ns + self._epoch_offset_ns) / NS_PER_S
        msg.channel = self.name
        for port in self._receivers:
            self._hand(port, msg)
        if self._rx_waiters:
            self._rx_cond.notify_all()

    def set_bus_off(self, active: bool, t_ns: int) -> None:
        """Enter (pending and in-flight frames are lost) or leave bus-off. Caller holds the lock."""
        self.bus_off = active
        if active:
            self._meter.lost_frames += len(self._pending)
            self._pending.clear()
            for port in self._receivers:
                self._meter.lost_frames += len(port.tx_backlog)
                port.tx_backlog.clear()
                port.tx_active = False
            if self._in_flight is not None:
                self._in_flight.aborted = True

    def enqueue_internal(self, frame_msg: can.Message, t_ns: int, babble: bool) -> None:
        """Put a frame of an internal source (babbling node) into arbitration. Lock held."""
        frame = _Frame(frame_msg, None, self.frame_time_ns(frame_msg),
                       arbitration_key(frame_msg.arbitration_id, frame_msg.is_extended_id,
                                       frame_msg.is_remote_frame))
        frame.babble = babble
        if not self.bus_off:
            self._enqueue(frame, t_ns)

    def schedule_internal(self, t_ns: int, callback: Callable[[], None]) -> None:
        """A medium-owned timer (fault windows). Caller holds the lock or is constructing."""
        self._push(t_ns, _TIMER, Timer(t_ns, callback))

    # -- statistics ----------------------------------------------------------------------------

    def load_report(self) -> LoadReport:
        """Bus-load statistics per second of medium time, plus totals."""
        with self._lock:
            return self._meter.report(time.monotonic_ns() if self._wall else self._now)

    # -- wall clock ----------------------------------------------------------------------------

    def _wall_loop(self) -> None:
        with self._lock:
            while not self._closed and self._external_wake is None:
                upcoming = self._run_wall_due()
                wait = None if upcoming is None else (upcoming - time.monotonic_ns()) / NS_PER_S
                self._loop_cond.wait(wait)

    def _run_wall_due(self) -> int | None:
        """Wall clock, lock held: process every event due by ``time.monotonic_ns()`` (events
        that become due meanwhile included); the time of the next event, ns, or ``None``."""
        while (event := self._next_event(time.monotonic_ns(), False)) is not None:
            t_ns, _seq, kind, payload = event
            self._dispatch(t_ns, kind, payload)
        events = self._events
        return events[0][0] if events else None

    def _wake_loop(self) -> None:
        """An event was added (lock held): the loop that runs the events must look again."""
        if self._external_wake is None:
            self._loop_cond.notify()
        else:
            self._external_wake()

    def drive_externally(self, wake: Callable[[], None]) -> None:
        """Wall clock: hand the event loop to the caller's own loop (the broker's ``select``).

        The medium's thread stops. From then on the caller runs :meth:`run_due` when the time it
        returned has come, so frames and timers run in the caller's thread, without a thread
        hand-off. ``wake()`` is called, with the medium lock held and from the thread that adds
        it, whenever an event is added (a send, a timer): it must not block, and a loop in
        another thread should then call :meth:`run_due` again.

        :param wake: the caller's wake-up.
        :raises VirtualBusOperationError: lockstep medium, or closed.
        """
        if not self._wall:
            raise VirtualBusOperationError("drive_externally() needs a wall-clock medium")
        with self._lock:
            self._check_open()
            self._external_wake = wake
            self._loop_cond.notify_all()
        thread = self._wall_thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=5.0)

    def run_due(self) -> int | None:
        """Wall clock, driven externally: process every event due by ``time.monotonic_ns()``,
        in order (events that become due meanwhile included).

        :return: the monotonic time of the next event, ns, or ``None`` if there is none (or the
            medium is closed).
        """
        with self._lock:
            if self._closed:
                return None
            return self._run_wall_due()

    # -- life cycle ----------------------------------------------------------------------------

    def _check_open(self) -> None:
        if self._closed:
            raise VirtualBusOperationError(f"medium {self.name!r} is closed")

    @property
    def closed(self) -> bool:
        """True after :meth:`close`."""
        return self._closed

    def close(self) -> None:
        """Stop the medium (and its wall-clock thread); idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._loop_cond.notify_all()
            self._rx_cond.notify_all()
        thread = self._wall_thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=5.0)
