"""The MCAP logging tap: bounded queue on the loop side, one writer thread on the disk side.

DESIGN.md "MCAP log": topics ``/can/rx``, ``/can/tx``, ``/psmc/state``, ``/events``;
metadata ``psmc_hil.config``, ``psmc_hil.drives``, ``psmc_hil.run``.

Loop side (:meth:`McapLogger.frame`, :meth:`~McapLogger.state`, :meth:`~McapLogger.event`):
each message is packed into a complete MCAP Message record by one precompiled
``struct.pack`` (``psmc_hil.log.cdr``) and appended to a bounded deque. In ``realtime``
mode a full queue drops the message and counts it (the loop never waits); in ``lockstep``
mode the call waits for room, so a lockstep log never loses anything and is byte-identical
for identical input.

Disk side: a writer thread drains the queue in batches of at most 256 items (then yields
the GIL: it holds it well under a millisecond at a time, and the compression and the file
writes release it) and owns the file, a
``psmc_hil.log.mcapfile.ChunkedMcapFile``: chunks per channel, closed every
``flush_interval_s`` of log time or ``chunk_size`` bytes, each flushed to the OS at once;
in ``realtime`` mode the open chunks are also written after ``flush_interval_s`` of wall
time without any message. A ``kill -9`` loses the open chunks and the queue: at most
``flush_interval_s`` plus the writer's latency (a few ms) of log time.

A write error (full disk, I/O error) stops the writing: the file is cut back to the end of
its last complete record (readable by the salvaging reader), :attr:`McapLogger.failed`
becomes true and the error is kept for :meth:`McapLogger.close`; the loop turns ``failed``
into a safe stop (``log_failed``). Bound: data is written when its chunk closes, at most
``flush_interval_s`` of log time after the chunk's first message, so the loop sees a failure
within 2 × ``flush_interval_s`` of log time of the first message that could not be written:
in ``lockstep`` exactly so (at each ``flush_interval_s`` of state log time the loop waits
until the writer has handled everything queued: the failure point is deterministic), in
``realtime`` plus the writer's lag behind the loop (milliseconds; the loop never waits).
Nothing here raises into the loop thread after construction except a programming error (a
record that does not fit the layout).
"""

from __future__ import annotations

import collections
import os
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import TracebackType
from typing import IO, Any, Final, Literal

import can

from psmc_hil import __version__
from psmc_hil.errors import LogWriteError, ParameterError
from psmc_hil.log import schemas
from psmc_hil.log.cdr import (
    OPCODE_MESSAGE,
    RECORD_PREFIX_SIZE,
    CdrError,
    CycleStateEncoder,
    FrameEncoder,
    encode_log,
)
from psmc_hil.log.mcapfile import ChunkedMcapFile, Compression, choose_compression
from psmc_hil.log.records import CycleRecord
from psmc_hil.log.schemas import CycleFlag, LogLevel
from psmc_hil.log.sink_feed import ChannelInfo, SinkFeed
from psmc_hil.log.sinks import SinkSpec

Mode = Literal["lockstep", "realtime"]

#: Channel ids, in registration order (fixed, so files of identical runs are identical).
CHANNEL_RX: Final = 1
CHANNEL_TX: Final = 2
CHANNEL_STATE: Final = 3
CHANNEL_EVENTS: Final = 4
_CHANNELS: Final = {
    CHANNEL_RX: (schemas.TOPIC_CAN_RX, schemas.FRAME_SCHEMA),
    CHANNEL_TX: (schemas.TOPIC_CAN_TX, schemas.FRAME_SCHEMA),
    CHANNEL_STATE: (schemas.TOPIC_STATE, schemas.CYCLE_STATE_SCHEMA),
    CHANNEL_EVENTS: (schemas.TOPIC_EVENTS, schemas.LOG_SCHEMA),
}
_TOPICS: Final = {channel_id: topic for channel_id, (topic, _schema) in _CHANNELS.items()}
#: Items the writer thread handles before it lets other threads have the GIL.
_BATCH: Final = 256
#: Writer-thread poll period when the queue is empty, s (lockstep).
_POLL_S: Final = 0.002
#: Real time: the writer sleeps until a cycle's state is logged (the cycle's slack after its
#: RPDOs), so it works in the slack, not while the loop waits for feedback; this long at most, s.
_REALTIME_IDLE_WAIT_S: Final = 0.05
_ITEM_MESSAGE: Final = 0
_ITEM_METADATA: Final = 1
#: MCAP message sequence numbers are u32 and wrap.
_U32: Final = 0xFFFF_FFFF


@dataclass(frozen=True)
class LogStats:
    """What :meth:`McapLogger.close` reports.

    :param written: messages written per topic.
    :param dropped: messages not written per topic (queue full in real time, or after a
        write error).
    :param bytes: size of the file, bytes.
    :param chunks: chunks written.
    :param errors: one line per error of the writer thread (empty when all went well).
    """

    written: dict[str, int]
    dropped: dict[str, int]
    bytes: int
    chunks: int
    errors: tuple[str, ...] = field(default=())

    @property
    def dropped_total(self) -> int:
        """All messages not written."""
        return sum(self.dropped.values())


class McapLogger:
    """Logs frames, cycle states, events and metadata of one run to an MCAP file.

    Usable as a context manager (``close()`` on exit). Methods marked RT-safe never block
    in ``realtime`` mode and never raise on I/O problems.

    :param path: the file to create, or an open binary stream (not closed by the logger).
    :param n: Cartesian dimensions of the states. :param m: joints.
    :param channel_name: the CAN channel name, written as every header's frame_id.
    :param mode: ``"lockstep"`` (a full queue waits: deterministic, nothing lost) or
        ``"realtime"`` (a full queue drops and counts).
    :param queue_size: messages the queue holds.
    :param chunk_size: uncompressed bytes after which a chunk closes.
    :param flush_interval_s: log time after which a chunk closes, s (≤ 0.25 keeps the loss
        of a ``kill -9`` ≤ 0.5 s).
    :param metadata: metadata records written at the start, ``{name: {key: value}}``.
    :param compression: ``"auto"``, ``"lz4"``, ``"zstd"`` or ``"none"``
        (:func:`choose_compression`).
    :param writer_gate: for tests: the writer thread drains only while this event is set.
    :param log_time_offset_ns: added to every message's MCAP log and publish time, not to
        the stamps in the message data (lockstep: the run's real start, so viewers show
        wall-clock time while the data stay byte-identical; ``psmc_hil.log.mcapfile``).
    :param sinks: where the writer also hands every message it writes (the live view;
        :mod:`psmc_hil.log.sinks`), opened by the writer thread.
    :raises LogWriteError: the file cannot be created or its start written.
    :raises ParameterError: a bad argument (sizes, mode, compression, metadata types).
    :raises CdrError: channel_name contains NUL.
    """

    def __init__(
        self,
        path: str | os.PathLike[str] | IO[bytes],
        *,
        n: int,
        m: int,
        channel_name: str,
        mode: Mode = "lockstep",
        queue_size: int = 65536,
        chunk_size: int = 512 * 1024,
        flush_interval_s: float = 0.25,
        metadata: Mapping[str, Mapping[str, str]] | None = None,
        compression: Compression = "auto",
        writer_gate: threading.Event | None = None,
        log_time_offset_ns: int = 0,
        sinks: Sequence[SinkSpec] = (),
    ) -> None:
        if mode not in ("lockstep", "realtime"):
            raise ParameterError(f"logger mode must be lockstep or realtime, got {mode!r}")
        if queue_size < 1 or chunk_size < 1 or not flush_interval_s > 0:
            raise ParameterError(
                "logger queue_size and chunk_size must be >= 1 and flush_interval_s > 0"
            )
        if not 0 <= log_time_offset_ns < 2**63:
            raise ParameterError(f"log time offset {log_time_offset_ns} ns out of range")
        codec = choose_compression(compression)
        self._frames = FrameEncoder(channel_name)
        self._states = CycleStateEncoder(n, m, channel_name)
        checked = {name: _checked_metadata(name, data) for name, data in (metadata or {}).items()}
        self._path = os.fspath(path) if isinstance(path, (str, os.PathLike)) else "<stream>"
        self._realtime = mode == "realtime"
        self._maxsize = queue_size
        self._queue: collections.deque[tuple[int, int, int, Any]] = collections.deque()
        self._space = threading.Event()
        self._wake = threading.Event()
        self._gate = writer_gate
        self._seq = {CHANNEL_RX: 0, CHANNEL_TX: 0, CHANNEL_STATE: 0, CHANNEL_EVENTS: 0}
        self._dropped = {channel_id: 0 for channel_id in _TOPICS}
        self._drops_total = 0
        self._drops_flagged = 0
        self._written = {channel_id: 0 for channel_id in _TOPICS}
        self._errors: list[str] = []
        self._failed = False
        self._closing = False
        self._stats: LogStats | None = None
        self._close_lock = threading.Lock()
        #: Guards what both threads change: the /events sequence and the drop counters.
        self._count_lock = threading.Lock()
        try:
            if isinstance(path, (str, os.PathLike)):
                stream: IO[bytes] = open(path, "wb")  # noqa: SIM115 - owned by ChunkedMcapFile
                owns = True
            else:
                stream, owns = path, False
        except OSError as exc:
            raise LogWriteError(f"cannot create log {self._path}: {exc.strerror or exc}") from None
        self._file = ChunkedMcapFile(
            stream,
            codec,
            chunk_size,
            int(flush_interval_s * 1e9),
            owns_stream=owns,
            log_time_offset_ns=log_time_offset_ns,
        )
        self._idle_s = flush_interval_s
        self._sink_specs = tuple(sinks)
        self._log_time_offset_ns = log_time_offset_ns
        self._feed: SinkFeed | None = None
        self._barrier_interval_ns = int(flush_interval_s * 1e9)
        self._next_barrier_ns: int | None = None
        self._in_batch = False
        try:
            self._file.start("ros2", f"psmc-hil/{__version__}")
            ids = {
                name: self._file.add_schema(name, schemas.SCHEMA_ENCODING, text)
                for name, text in schemas.SCHEMAS.items()
            }
            for channel_id, (topic, schema) in _CHANNELS.items():
                self._file.add_channel(channel_id, topic, schemas.MESSAGE_ENCODING, ids[schema])
            for name, data in checked.items():
                self._file.add_metadata(name, data)
        except OSError as exc:
            self._file.close_stream()
            raise LogWriteError(f"cannot write log {self._path}: {exc.strerror or exc}") from None
        self._writer_thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
        self._writer_thread.start()

    # ------------------------------------------------------------------ loop side

    @property
    def failed(self) -> bool:
        """True once the writer thread stopped on an error (the loop makes a safe stop). RT-safe."""
        return self._failed

    @property
    def dropped(self) -> int:
        """Messages dropped so far. RT-safe."""
        return self._drops_total

    @property
    def pending(self) -> int:
        """Messages in the queue, not yet handed to the file. RT-safe."""
        return len(self._queue)

    @property
    def path(self) -> str:
        """The log file's path (``"<stream>"`` for a stream)."""
        return self._path

    def _put(self, channel_id: int, t_ns: int, record: bytes) -> bool:
        queue = self._queue
        if len(queue) >= self._maxsize and not self._wait_for_room():
            self._dropped[channel_id] += 1
            self._drops_total += 1
            return False
        queue.append((_ITEM_MESSAGE, channel_id, t_ns, record))
        return True

    def _wait_for_room(self) -> bool:
        """Realtime: False at once. Lockstep: wait until the writer made room (or failed)."""
        if self._realtime or self._failed or self._closing:
            return False
        while len(self._queue) >= self._maxsize:
            self._space.clear()
            if len(self._queue) < self._maxsize:
                break
            if self._failed or not self._writer_thread.is_alive():
                return False
            self._wake.set()  # do not let the writer sleep out its poll period
            self._space.wait(0.05)
        return True

    def frame(self, direction: Literal["rx", "tx"], msg: can.Message, t_ns: int) -> None:
        """Log one CAN frame on ``/can/rx`` or ``/can/tx`` at log time ``t_ns`` (ns). RT-safe.

        :raises ParameterError: direction is neither "rx" nor "tx".
        """
        if direction == "rx":
            channel_id = CHANNEL_RX
        elif direction == "tx":
            channel_id = CHANNEL_TX
        else:
            raise ParameterError(f"frame direction must be rx or tx, got {direction!r}")
        if self._failed or self._closing:
            self._lost(channel_id)
            return
        seq = self._seq[channel_id] = (self._seq[channel_id] + 1) & _U32
        try:
            record = self._frames.record(channel_id, seq, t_ns, msg)
        except Exception as exc:  # a malformed frame must not stop the loop
            self._note_error(f"frame not encodable at t={t_ns} ns: {exc}")
            self._lost(channel_id)
            return
        self._put(channel_id, t_ns, record)

    def state(self, rec: CycleRecord, t_ns: int) -> None:
        """Log one cycle state on ``/psmc/state`` at log time ``t_ns`` (ns). RT-safe.

        When messages were dropped since the last logged state, this state carries
        ``CycleFlag.LOG_DROPS``.

        :raises CdrError: ``rec`` does not fit the logger's n and m (a programming error).
        """
        if self._failed or self._closing:
            self._lost(CHANNEL_STATE)
            return
        drops = self._drops_total
        extra = CycleFlag.LOG_DROPS if drops != self._drops_flagged else 0
        seq = self._seq[CHANNEL_STATE] = (self._seq[CHANNEL_STATE] + 1) & _U32
        record = self._states.record(CHANNEL_STATE, seq, t_ns, rec, extra)
        if self._put(CHANNEL_STATE, t_ns, record):
            self._drops_flagged = drops
        if self._realtime:
            self._wake.set()  # the cycle is done: the writer has its slack until the next SYNC
            return
        barrier = self._next_barrier_ns
        if barrier is None:
            self._next_barrier_ns = t_ns + self._barrier_interval_ns
        elif t_ns >= barrier:
            self._next_barrier_ns = t_ns + self._barrier_interval_ns
            self._wait_written()

    def _wait_written(self) -> None:
        """Lockstep: wait until the writer has handled everything queued (or failed)."""
        while (self._queue or self._in_batch) and not self._failed:
            if not self._writer_thread.is_alive():
                return
            self._space.clear()
            self._wake.set()
            self._space.wait(0.05)

    def event(self, level: int, name: str, text: str, t_ns: int) -> None:
        """Log one event on ``/events`` (``rcl_interfaces/msg/Log``). RT-safe, but encodes
        strings: keep it off the per-cycle path.

        :param level: a :class:`~psmc_hil.log.schemas.LogLevel` value.
        """
        if self._failed or self._closing:
            self._lost(CHANNEL_EVENTS)
            return
        with self._count_lock:
            try:
                seq = (self._seq[CHANNEL_EVENTS] + 1) & _U32
                record = _event_record(seq, t_ns, level, name, text)
            except CdrError as exc:
                self._note_error(f"event not encodable at t={t_ns} ns: {exc}")
                self._dropped[CHANNEL_EVENTS] += 1
                self._drops_total += 1
                return
            self._seq[CHANNEL_EVENTS] = seq
        self._put(CHANNEL_EVENTS, t_ns, record)

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Write a metadata record ``name`` (in queue order). Not for the cycle path.

        :raises ParameterError: a key or value is not a string.
        """
        checked = _checked_metadata(name, data)
        if self._failed or self._closing:
            return
        if len(self._queue) >= self._maxsize and not self._wait_for_room():
            self._note_error(f"metadata {name} dropped: log queue full")
            return
        self._queue.append((_ITEM_METADATA, 0, 0, (name, checked)))

    def _lost(self, channel_id: int) -> None:
        with self._count_lock:
            self._dropped[channel_id] += 1
            self._drops_total += 1

    def _note_error(self, text: str) -> None:
        if len(self._errors) < 100:
            self._errors.append(text)

    # ------------------------------------------------------------------ writer thread

    def _run(self) -> None:
        if self._sink_specs:
            self._feed = SinkFeed(self._sink_specs, _channel_infos(), self._note_error)
        idle_since = time.monotonic()
        reported = 0
        queue = self._queue
        while True:
            if self._gate is not None and not self._closing:
                self._gate.wait(0.05)
                if not self._gate.is_set():
                    continue
            handled = 0
            self._in_batch = True
            while queue and handled < _BATCH:
                kind, channel_id, t_ns, payload = queue.popleft()
                handled += 1
                if self._failed:
                    if kind == _ITEM_MESSAGE:
                        self._lost(channel_id)
                    continue
                try:
                    if kind == _ITEM_MESSAGE:
                        self._file.add_message(channel_id, t_ns, payload)
                        self._written[channel_id] += 1
                        if self._feed:
                            self._fed(channel_id, t_ns, payload)
                    else:
                        self._file.add_metadata(*payload)
                except Exception as exc:  # the loop must never see the writer die
                    self._fail(exc)
                    if kind == _ITEM_MESSAGE:
                        self._lost(channel_id)
            self._in_batch = False
            if handled:
                self._space.set()
                idle_since = time.monotonic()
                if self._drops_total != reported and not queue and not self._failed:
                    reported = self._report_drops(reported)
                if handled == _BATCH:
                    time.sleep(0)  # hand the GIL to the loop thread
                continue
            if self._closing:
                break
            if (
                self._realtime
                and not self._failed
                and time.monotonic() - idle_since >= self._idle_s
            ):
                self._guarded(self._file.close_open_chunks)
                idle_since = time.monotonic()
            self._wake.wait(_REALTIME_IDLE_WAIT_S if self._realtime else _POLL_S)
            self._wake.clear()
        if not self._failed:
            if self._drops_total != reported:
                self._report_drops(reported)
            self._guarded(self._file.finish)
        self._file.close_stream()
        if self._feed is not None:
            self._feed.close()

    def _fed(self, channel_id: int, t_ns: int, record: bytes) -> None:
        """Hand a written record to the sinks: its data, at its log time in the file."""
        if self._feed is not None:
            data = record[RECORD_PREFIX_SIZE:]
            self._feed.message(channel_id, t_ns + self._log_time_offset_ns, data)

    def _report_drops(self, reported: int) -> int:
        """Write a WARN event about the drops since the last report; returns the new total."""
        with self._count_lock:
            total = self._drops_total
            per_topic = ", ".join(f"{_TOPICS[c]} {k}" for c, k in self._dropped.items() if k)
            seq = self._seq[CHANNEL_EVENTS] = (self._seq[CHANNEL_EVENTS] + 1) & _U32
        text = f"log queue overflow: {total - reported} messages dropped ({per_topic} in total)"
        t_ns = self._file.last_log_time
        record = _event_record(seq, t_ns, LogLevel.WARN, "logger", text)
        if self._guarded(lambda: self._file.add_message(CHANNEL_EVENTS, t_ns, record)):
            self._written[CHANNEL_EVENTS] += 1
            self._fed(CHANNEL_EVENTS, t_ns, record)
        return total

    def _guarded(self, action: Any) -> bool:
        try:
            action()
        except Exception as exc:
            self._fail(exc)
            return False
        return True

    def _fail(self, exc: BaseException) -> None:
        if isinstance(exc, OSError):
            what = exc.strerror or str(exc)
        else:
            what = f"{type(exc).__name__}: {exc}"
        self._note_error(f"writing {self._path} failed: {what}")
        self._failed = True
        self._file.cut_back()
        self._space.set()

    # ------------------------------------------------------------------ closing

    def close(self) -> LogStats:
        """Write what is queued, the summary and the footer; close the file. Idempotent.

        Waits for the writer thread (not RT-safe). Never raises for I/O problems: they are
        in the returned :attr:`LogStats.errors`.
        """
        with self._close_lock:
            if self._stats is not None:
                return self._stats
            self._closing = True
            self._wake.set()
            self._writer_thread.join()
            while self._queue:  # put by another thread after the writer's last look
                kind, channel_id, _t_ns, _payload = self._queue.popleft()
                if kind == _ITEM_MESSAGE:
                    self._lost(channel_id)
            size = self._file.good_offset
            self._stats = LogStats(
                written={_TOPICS[c]: k for c, k in self._written.items()},
                dropped={_TOPICS[c]: k for c, k in self._dropped.items()},
                bytes=size,
                chunks=self._file.chunks,
                errors=tuple(self._errors),
            )
            return self._stats

    def __enter__(self) -> McapLogger:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def _channel_infos() -> list[ChannelInfo]:
    """The log's channels as the sinks are told of them."""
    return [
        (
            channel_id,
            topic,
            schemas.MESSAGE_ENCODING,
            schema,
            schemas.SCHEMA_ENCODING,
            schemas.SCHEMAS[schema].encode(),
        )
        for channel_id, (topic, schema) in _CHANNELS.items()
    ]


def _event_record(seq: int, t_ns: int, level: int, name: str, text: str) -> bytes:
    payload = encode_log(t_ns, level, name, text)
    prefix = bytes([OPCODE_MESSAGE]) + (RECORD_PREFIX_SIZE - 9 + len(payload)).to_bytes(8, "little")
    prefix += CHANNEL_EVENTS.to_bytes(2, "little") + seq.to_bytes(4, "little")
    try:
        prefix += t_ns.to_bytes(8, "little") * 2
    except OverflowError as exc:
        raise CdrError(f"event time {t_ns} ns out of range") from exc
    return prefix + payload


def _checked_metadata(name: object, data: Mapping[Any, Any]) -> dict[str, str]:
    # Typed as objects: the values come from callers, and a compiled build checks types.
    checked = {k: v for k, v in data.items() if isinstance(k, str) and isinstance(v, str)}
    if not isinstance(name, str) or len(checked) != len(data):
        raise ParameterError(f"metadata {name!r}: names, keys and values must be strings")
    return checked
