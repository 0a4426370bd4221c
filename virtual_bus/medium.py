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
that wait for a busy bus, are arbitrated (lowest id first).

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
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Final, Literal

import can

from virtual_bus.errors import VirtualBusInitializationError, VirtualBusOperationError
from virtual_bus.faults import FaultInjector, FaultSpec, error_frame

if TYPE_CHECKING:
    from virtual_bus.port import Port

LOG = logging.getLogger(__name__)

Timing = Literal["exact", "worst"]
ClockKind = Literal["lockstep", "wall"]

NS_PER_S: Final = 1_000_000_000
DEFAULT_BITRATE: Final = 1_000_000

# Bits after the CRC sequence: CRC delimiter 1, ACK slot 1, ACK delimiter 1, EOF 7, IFS 3.
_TRAILER_BITS: Final = 13
# How far (simulated ns) one send may run frame chains before it returns.
SETTLE_HORIZON_NS: Final = 10_000_000
# An error flag (6) plus the error delimiter (8), after the frame that was destroyed.
ERROR_FRAME_BITS: Final = 14
_CRC15_POLY: Final = 0x4599


def _crc15_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 7
        for _ in range(8):
            crc = ((crc << 1) ^ _CRC15_POLY) if crc & 0x4000 else crc << 1
        table.append(crc & 0x7FFF)
    return tuple(table)


_CRC15_TABLE: Final = _crc15_table()


def _stuff_table(width: int) -> tuple[int, ...]:
    """Stuffing automaton over ``width``-bit chunks: ``[state | chunk]`` = stuffs << 16 | state.

    A state is ``(last wire bit v, run length c of v)``, c in 0..4, stored as ``(v*5 + c) << 8``.
    """
    table = [0] * (10 * 256)
    for v0 in (0, 1):
        for c0 in range(5):
            state = (v0 * 5 + c0) << 8
            for chunk in range(1 << width):
                v, c, stuffs = v0, c0, 0
                for i in range(width - 1, -1, -1):
                    bit = (chunk >> i) & 1
                    if bit == v:
                        c += 1
                    else:
                        v, c = bit, 1
                    if c == 5:  # a complementary stuff bit, which starts the next run
                        stuffs += 1
                        v, c = 1 - v, 1
                table[state | chunk] = stuffs << 16 | (v * 5 + c) << 8
    return tuple(table)


_STUFF8: Final = _stuff_table(8)
_STUFF7: Final = _stuff_table(7)
_STUFF_START: Final = (1 * 5 + 0) << 8  # nothing on the wire yet


def crc15(value: int, nbits: int) -> int:
    """CAN CRC-15 (polynomial 0x4599, initial value 0) of the ``nbits`` low bits of ``value``.

    Leading zero bits do not change a CRC with initial value 0, so the bit string is padded on
    the left to whole bytes and run through a byte table.

    :param value: the bits SOF..end of data, most significant bit first.
    :param nbits: how many bits of ``value`` are part of the stream.
    :return: the 15-bit CRC.
    """
    crc = 0
    table = _CRC15_TABLE
    for byte in value.to_bytes((nbits + 7) // 8, "big"):
        crc = ((crc << 8) & 0x7FFF) ^ table[((crc >> 7) ^ byte) & 0xFF]
    return crc


def stuff_bit_count(value: int, nbits: int) -> int:
    """Number of stuff bits CAN inserts into the ``nbits`` low bits of ``value`` (SOF..CRC).

    After five equal consecutive bits a complementary bit is inserted, and that stuff bit counts
    towards the next run. The stream is padded on the left with alternating bits ending in 1
    (they stuff nothing, and the first real bit is compared against a fresh state).

    :param value: the unstuffed bits, most significant first.
    :param nbits: stream length.
    :return: the number of inserted stuff bits.
    """
    return _stuff_run(value, nbits)[0]


def _stuff_run(value: int, nbits: int) -> tuple[int, int]:
    """``(stuff bits, automaton state)`` after the ``nbits`` low bits of ``value``."""
    pad = (-nbits) % 8
    stream = (0x55 & ((1 << pad) - 1)) << nbits | value
    table = _STUFF8
    state = _STUFF_START
    count = 0
    for byte in stream.to_bytes((nbits + pad) // 8, "big"):
        entry = table[state | byte]
        count += entry >> 16
        state = entry & 0xFF00
    return count, state


def unstuffed_bits(arbitration_id: int, is_extended: bool, is_remote: bool, dlc: int,
                   data: bytes) -> tuple[int, int]:
    """The frame's bits SOF..end of data as an integer, and their count (CRC excluded).

    :param arbitration_id: 11-bit or 29-bit identifier.
    :param is_extended: 29-bit (CAN 2.0B) frame format.
    :param is_remote: remote frame (RTR recessive, no data field).
    :param dlc: data length code, 0..8.
    :param data: the data bytes (ignored for a remote frame).
    :return: ``(bits, count)``.
    """
    rtr = 1 if is_remote else 0
    if is_extended:
        # SOF, ID[28:18], SRR=1, IDE=1, ID[17:0], RTR, r1=0, r0=0, DLC[3:0]
        head = ((((arbitration_id >> 18) << 2 | 0b11) << 18 | (arbitration_id & 0x3FFFF)) << 3
                | rtr << 2) << 4 | dlc
        count = 1 + 11 + 2 + 18 + 3 + 4
    else:
        # SOF, ID[10:0], RTR, IDE=0, r0=0, DLC[3:0]
        head = (arbitration_id << 3 | rtr << 2) << 4 | dlc
        count = 1 + 11 + 3 + 4
    if is_remote or not data:
        return head, count
    return head << (8 * len(data)) | int.from_bytes(data, "big"), count + 8 * len(data)


HeaderState = tuple[int, int, int, int]


def header_state(arbitration_id: int, is_extended: bool, is_remote: bool, dlc: int
                 ) -> HeaderState:
    """SOF..DLC of a frame, digested: ``(bit count, CRC register, stuff bits, stuffing state)``.

    The same for every frame with this id and DLC, so :class:`ExactTiming` caches it and only
    the data bytes and the CRC are run per frame.
    """
    head, count = unstuffed_bits(arbitration_id, is_extended, is_remote, dlc, b"")
    stuffs, state = _stuff_run(head, count)
    return count, crc15(head, count), stuffs, state


def bits_after_header(header: HeaderState, data: bytes | bytearray) -> int:
    """Bit length of the frame whose SOF..DLC is ``header`` and whose data is ``data``."""
    count, crc, stuffs, state = header
    crc_table = _CRC15_TABLE
    stuff = _STUFF8
    for byte in data:
        crc = ((crc << 8) & 0x7FFF) ^ crc_table[((crc >> 7) ^ byte) & 0xFF]
        entry = stuff[state | byte]
        stuffs += entry >> 16
        state = entry & 0xFF00
    entry = _STUFF7[state | crc >> 8]  # the CRC sequence: its top 7 bits, then the low 8
    stuffs += entry >> 16
    stuffs += stuff[(entry & 0xFF00) | (crc & 0xFF)] >> 16
    return count + 8 * len(data) + 15 + stuffs + _TRAILER_BITS


def exact_frame_bits(arbitration_id: int, is_extended: bool, is_remote: bool, dlc: int,
                     data: bytes) -> int:
    """Bit length of a CAN 2.0 frame on the wire, stuffing counted from its real bits.

    SOF..CRC (the CRC-15 computed for real) with stuff bits, plus CRC delimiter, ACK, EOF and
    the 3-bit interframe space.

    :param data: data bytes on the wire (empty for a remote frame).
    :return: bit times the frame occupies the bus.
    """
    return bits_after_header(header_state(arbitration_id, is_extended, is_remote, dlc),
                             b"" if is_remote else data)


class ExactTiming:
    """:func:`exact_frame_bits` with a bounded cache of the header digests of recent ids: per
    frame only the data bytes and the CRC are run (a few hundred ns compiled; a cache of whole
    frames cost more on a hit than this on every frame, and PDO data changes every cycle).

    :param max_headers: header digests kept before the cache starts over.
    """

    def __init__(self, max_headers: int = 4096) -> None:
        self._headers: dict[int, HeaderState] = {}
        self._max = max_headers

    def bits(self, arbitration_id: int, is_extended: bool, is_remote: bool, dlc: int,
             data: bytes | bytearray) -> int:
        """Bit length of the frame (see :func:`exact_frame_bits`). RT-safe."""
        key = arbitration_id << 6 | (32 if is_extended else 0) | (16 if is_remote else 0) | dlc
        header = self._headers.get(key)
        if header is None:
            if len(self._headers) >= self._max:
                self._headers.clear()
            header = self._headers[key] = header_state(arbitration_id, is_extended, is_remote,
                                                       dlc)
        return bits_after_header(header, data)


def worst_frame_bits(is_extended: bool, is_remote: bool, nbytes: int) -> int:
    """Worst-case bit length: 55 + 10n (standard) or 80 + 10n (extended), IFS included.

    :param nbytes: data bytes on the wire (0 for a remote frame).
    :return: bit times.
    """
    n = 0 if is_remote else nbytes
    return (80 if is_extended else 55) + 10 * n


def arbitration_key(arbitration_id: int, is_extended: bool, is_remote: bool) -> int:
    """The arbitration field as one integer: the lower key wins the bus.

    Standard: ID[10:0], RTR, IDE=0. Extended: ID[28:18], SRR=1, IDE=1, ID[17:0], RTR. So a
    standard frame beats an extended one with the same base id, and data beats remote.
    """
    rtr = 1 if is_remote else 0
    if is_extended:
        return ((arbitration_id >> 18) << 2 | 0b11) << 19 | (arbitration_id & 0x3FFFF) << 1 | rtr
    return (arbitration_id << 2 | rtr << 1) << 19


@dataclass(frozen=True)
class SecondLoad:
    """Bus activity in one second of medium time.

    :param second: index of the second since the medium started.
    :param busy_ns: ns the bus was occupied in that second.
    :param frames: frames (data, remote and error) that ended in that second.
    :param error_frames: error frames among them.
    """

    second: int
    busy_ns: int
    frames: int
    error_frames: int

    @property
    def busy_fraction(self) -> float:
        """Fraction of the second the bus was occupied, 0..1."""
        return self.busy_ns / NS_PER_S


@dataclass(frozen=True)
class LoadReport:
    """Bus-load statistics: recent seconds (bounded history) plus totals since start.

    :param seconds: the kept seconds, oldest first; the last one may still be in progress.
    :param elapsed_ns: medium time since start, ns.
    :param busy_ns: total bus-occupied time, ns.
    :param frames: total frames on the wire.
    :param error_frames: total error frames.
    :param lost_frames: frames that never made it (dropped, bus-off).
    """

    seconds: tuple[SecondLoad, ...]
    elapsed_ns: int
    busy_ns: int
    frames: int
    error_frames: int
    lost_frames: int

    @property
    def busy_fraction(self) -> float:
        """Mean bus load since start, 0..1 (0 before any time elapsed)."""
        return self.busy_ns / self.elapsed_ns if self.elapsed_ns > 0 else 0.0

    @property
    def peak_busy_fraction(self) -> float:
        """Highest per-second load among the kept seconds, 0..1."""
        return max((s.busy_fraction for s in self.seconds), default=0.0)


class LoadMeter:
    """Per-second bus-load accounting in O(1) memory per kept second.

    :param origin_ns: medium time of second 0.
    :param history_seconds: how many seconds the ring keeps.
    """

    def __init__(self, origin_ns: int, history_seconds: int) -> None:
        self._origin = origin_ns
        self._ring: deque[list[int]] = deque(maxlen=history_seconds)
        self._ring.append([0, 0, 0, 0])  # [second, busy_ns, frames, error_frames]
        self.busy_ns = 0
        self.frames = 0
        self.error_frames = 0
        self.lost_frames = 0

    def _entry(self, second: int) -> list[int] | None:
        ring = self._ring
        current = ring[-1][0]
        if second > current:
            gap = min(second - current, ring.maxlen or 1)
            for s in range(second - gap + 1, second + 1):
                ring.append([s, 0, 0, 0])
            return ring[-1]
        back = current - second
        return ring[-1 - back] if back < len(ring) else None

    def add_frame(self, start_ns: int, end_ns: int, is_error: bool) -> None:
        """Account one frame that occupied the bus over ``[start_ns, end_ns)``."""
        rel, rel_end = start_ns - self._origin, end_ns - self._origin
        self.busy_ns += rel_end - rel
        self.frames += 1
        entry = self._ring[-1]
        base = entry[0] * NS_PER_S
        if not is_error and base <= rel and rel_end <= base + NS_PER_S:  # the common case
            entry[1] += rel_end - rel
            entry[2] += 1
            return
        while rel < rel_end:
            second = rel // NS_PER_S
            seg_end = min(rel_end, (second + 1) * NS_PER_S)
            seg = self._entry(second)
            if seg is not None:
                seg[1] += seg_end - rel
            rel = seg_end
        last = self._entry((rel_end - 1) // NS_PER_S)
        if last is not None:
            last[2] += 1
        if is_error:
            self.error_frames += 1
            if last is not None:
                last[3] += 1

    def report(self, now_ns: int) -> LoadReport:
        """A snapshot; seconds without traffic up to ``now_ns`` appear as zeros."""
        elapsed = max(0, now_ns - self._origin)
        self._entry(max(0, elapsed - 1) // NS_PER_S)
        return LoadReport(
            seconds=tuple(SecondLoad(*e) for e in self._ring),
            elapsed_ns=elapsed,
            busy_ns=self.busy_ns,
            frames=self.frames,
            error_frames=self.error_frames,
            lost_frames=self.lost_frames,
        )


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
    """One copy per frame, shared read-only by every receiver (no per-receiver deepcopy)."""
    out = can.Message.__new__(can.Message)
    out.timestamp = 0.0
    out.arbitration_id = msg.arbitration_id
    out.is_extended_id = msg.is_extended_id
    out.is_remote_frame = msg.is_remote_frame
    out.is_error_frame = False
    out.channel = channel
    out.dlc = msg.dlc
    out.data = bytearray() if msg.is_remote_frame else bytearray(msg.data)
    out.is_fd = False
    out.is_rx = True
    out.bitrate_switch = False
    out.error_state_indicator = False
    return out


class Medium:
    """One CAN segment on a simulated (lockstep) or wall clock.

    :param bitrate: bit/s, > 0.
    :param timing: ``"exact"`` (stuff bits counted from the frame's bits) or ``"worst"``
        (55 + 10n / 80 + 10n).
    :param clock: ``"lockstep"`` (time moves only in :meth:`advance_to` / :meth:`run_frames`)
        or ``"wall"`` (a thread on ``time.monotonic_ns()``).
    :param faults: fault specifications (:mod:`virtual_bus.faults`).
    :param seed: seed of the medium's own ``random.Random`` used by the faults.
    :param name: channel name; receivers see it as ``Message.channel``.
    :param history_seconds: seconds of per-second load statistics kept.
    :raises VirtualBusInitializationError: on a bad parameter.
    """

    def __init__(self, *, bitrate: int = DEFAULT_BITRATE, timing: Timing = "exact",
                 clock: ClockKind = "lockstep", faults: Sequence[FaultSpec] = (), seed: int = 0,
                 name: str = "", history_seconds: int = 3600) -> None:
        if isinstance(bitrate, bool) or not isinstance(bitrate, int) or bitrate <= 0:
            raise VirtualBusInitializationError(f"bitrate must be a positive int, not {bitrate!r}")
        if timing not in ("exact", "worst"):
            raise VirtualBusInitializationError(f"timing must be exact or worst, not {timing!r}")
        if clock not in ("lockstep", "wall"):
            raise VirtualBusInitializationError(f"clock must be lockstep or wall, not {clock!r}")
        if history_seconds < 1:
            raise VirtualBusInitializationError("history_seconds must be >= 1")
        self.bitrate = bitrate
        self.timing: Timing = timing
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
        simulated at once without moving the clock. Wall mode: ``time.monotonic_ns()``.
        """
        if self._wall:
            return time.monotonic_ns()
        if self._depth and threading.get_ident() == self._dispatcher:
            return self._now
        return self._clock

    @property
    def event_time_ns(self) -> int:
        """Time of the event being processed, or of the last one processed, ns."""
        return self._now

    def device_now_ns(self) -> int:
        """Time as a device on the bus sees it, ns (:meth:`Port.now_ns`). RT-safe.

        Lockstep: the time up to which the bus has been simulated, which may be ahead of the
        clock after a send; device callbacks have run up to it, so a device never sees time go
        back. Wall mode: ``time.monotonic_ns()``.
        """
        return time.monotonic_ns() if self._wall else self._now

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

    def _run_events(self, limit_ns: float, frames_only: bool) -> None:
        """Dispatch events in ``(time, sequence)`` order up to ``limit_ns`` (lockstep).

        ``frames_only``: stop, like :meth:`_step_frames`, at a timer once the bus is quiescent
        (cancelled timers on top are dropped); otherwise every event up to the limit runs. One
        loop for the whole run: the dispatching state (:attr:`_depth`, the dispatcher) is set
        once, as :meth:`_dispatch` would set it for each event.
        """
        events = self._events
        pending = self._pending
        heappop = heapq.heappop
        outer = self._depth
        if not outer:
            self._dispatcher = threading.get_ident()
        self._depth = outer + 1
        try:
            while events:
                t_ns, _seq, kind, payload = events[0]
                if kind == _FRAME_END:
                    if t_ns > limit_ns:
                        return
                    heappop(events)
                    self._now = t_ns
                    self._end_frame(payload, t_ns)
                elif kind == _ARBITRATE:
                    if t_ns > limit_ns:
                        return
                    heappop(events)
                    self._now = t_ns
                    self._arb_scheduled = False
                    if not self._busy and pending:
                        self._start(heappop(pending)[2], t_ns)
                elif kind == _TIMER:
                    if frames_only:
                        if payload.cancelled:
                            heappop(events)
                            continue
                        if not (self._busy or pending or self._delayed):
                            break
                    if t_ns > limit_ns:
                        return
                    heappop(events)
                    self._now = t_ns
                    if not payload.cancelled:
                        self._call(payload.callback)
                else:
                    if t_ns > limit_ns:
                        return
                    heappop(events)
                    self._dispatch_delayed(payload, t_ns)
            if frames_only:
                self._hold = False
        finally:
            self._depth = outer

    def _step_frames(self, limit_ns: float) -> bool:
        """Process the next event of a frame chain; False once the bus is quiescent.

        While a frame is pending, delayed or on the bus, events (timers included) are processed
        in time order: the frame's end lies ahead and time must reach it. With the bus idle
        and nothing pending, a timer is never run: that would be a jump in time.
        """
        events = self._events
        while events:
            top = events[0]
            if top[2] >= _TIMER:
                if top[3].cancelled:
                    heapq.heappop(events)
                    continue
                if not (self._busy or self._pending or self._delayed):
                    break
            if top[0] > limit_ns:
                return False
            self._dispatch(*heapq.heappop(events))
            return True
        self._hold = False
        return False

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
        :return: the frame, or ``None`` on timeout.
        :raises VirtualBusOperationError: if the port or the medium is closed.
        """
        deadline = None if timeout is None else time.monotonic() + timeout
        queue = port.queue
        with self._lock:
            while True:
                if queue:
                    msg = queue.popleft()
                    if not self._wall and threading.get_ident() == self._owner:
                        end = round(msg.timestamp * NS_PER_S)
                        if end > self._clock:
                            self._clock = end
                    return msg
                if port.closed or self._closed:
                    raise VirtualBusOperationError(f"port {port.name!r} is closed")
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
        if self.timing == "worst":
            return worst_frame_bits(msg.is_extended_id, remote, 0 if remote else len(msg.data))
        return self._exact.bits(msg.arbitration_id, msg.is_extended_id, remote, msg.dlc,
                                b"" if remote else msg.data)

    def frame_time_ns(self, msg: can.Message) -> int:
        """Time ``msg`` occupies the bus, ns (interframe space included)."""
        return self.frame_bits(msg) * NS_PER_S // self.bitrate

    def submit(self, sender: Port | None, msg: can.Message, strict: bool) -> None:
        """Queue ``msg`` for arbitration at the current medium time.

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
        # frame_bits(), _copy_message() and arbitration_key() inline: the per-frame hot path.
        remote = msg.is_remote_frame
        data = msg.data
        dlc = msg.dlc
        if msg.is_fd or dlc > 8 or len(data) > 8:
            raise VirtualBusOperationError("only CAN 2.0 frames with dlc 0..8 are supported")
        if remote:
            data = bytearray()
            bits = (worst_frame_bits(extended, True, 0) if self.timing == "worst"
                    else self._exact.bits(arbitration_id, extended, True, dlc, b""))
        else:
            data = bytearray(data)
            bits = (worst_frame_bits(extended, False, len(data)) if self.timing == "worst"
                    else self._exact.bits(arbitration_id, extended, False, dlc, data))
        copy = _new_message()
        copy.timestamp = 0.0
        copy.arbitration_id = arbitration_id
        copy.is_extended_id = extended
        copy.is_remote_frame = remote
        copy.is_error_frame = False
        copy.channel = self.name
        copy.dlc = dlc
        copy.data = data
        copy.is_fd = False
        copy.is_rx = True
        copy.bitrate_switch = False
        copy.error_state_indicator = False
        frame = _Frame(copy, sender, bits * NS_PER_S // self.bitrate,
                       arbitration_key(arbitration_id, True, remote) if extended
                       else (arbitration_id << 2 | (2 if remote else 0)) << 19)
        with self._lock:
            if self._closed:
                raise VirtualBusOperationError(f"medium {self.name!r} is closed")
            if self.bus_off:
                if strict:
                    raise VirtualBusOperationError(f"bus {self.name!r} is bus-off")
                self._meter.lost_frames += 1
                return
            now = time.monotonic_ns() if self._wall else self._now
            if not self._depth and self._clock < now and threading.get_ident() == self._owner:
                self._clock = now  # the frame cannot go out before the bus activity simulated
            delay: int | None = 0
            if self._faults is not None:
                delay = self._faults.on_submit(frame, now)
            if delay is None:
                self._meter.lost_frames += 1
                return
            if delay > 0:
                self._delayed += 1
                self._push(now + delay, _DELAYED, frame)
            elif (not self._busy and not self._pending and not self._depth and not self._wall
                  and not (self._events and self._events[0][0] <= now)):
                # Nothing else can compete at this instant: the frame starts at once.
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
        self._seq += 1
        heapq.heappush(self._pending, (frame.key, self._seq, frame))
        if not self._busy and not self._arb_scheduled:
            self._arb_scheduled = True
            self._push(now, _ARBITRATE, None)

    def _dispatch(self, t_ns: int, _seq: int, kind: int, payload: Any) -> None:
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
                sender = frame.sender
                for port in self._receivers:
                    if port is sender:
                        if port.receive_own:
                            self._hand_own(port, msg)
                        continue
                    callback = port.on_frame
                    if callback is None:
                        port.queue.append(msg)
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
        own = _copy_message(msg, msg.channel)
        own.timestamp = msg.timestamp
        own.is_rx = False
        self._hand(port, own)

    def _hand(self, port: Port, msg: can.Message) -> None:
        callback = port.on_frame
        if callback is None:
            port.queue.append(msg)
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
        events = self._events
        with self._lock:
            while not self._closed and self._external_wake is None:
                now = time.monotonic_ns()
                while events and events[0][0] <= now:
                    self._dispatch(*heapq.heappop(events))
                    now = time.monotonic_ns()
                wait = (events[0][0] - now) / NS_PER_S if events else None
                self._loop_cond.wait(wait)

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
        events = self._events
        with self._lock:
            if self._closed:
                return None
            now = time.monotonic_ns()
            while events and events[0][0] <= now:
                self._dispatch(*heapq.heappop(events))
                now = time.monotonic_ns()
            return events[0][0] if events else None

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
