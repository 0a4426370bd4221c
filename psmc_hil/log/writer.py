"""The MCAP logging tap: the loop's side packs records into a bounded queue; the file is
written by another process (real time, through a shared-memory ring) or a thread (lockstep,
through an in-process deque).

DESIGN.md "MCAP log": topics ``/can/rx``, ``/can/tx``, ``/psmc/state``, ``/events``;
metadata ``psmc_hil.config``, ``psmc_hil.drives``, ``psmc_hil.run``.

Loop side (:meth:`McapLogger.frame`, :meth:`~McapLogger.state`, :meth:`~McapLogger.event`):
each message is packed into a complete MCAP Message record by one precompiled
``struct.pack`` (``psmc_hil.log.cdr``) and handed to the writer: for a writer process,
copied into a bounded single-producer ring in shared memory (``psmc_hil.log.ring``: a copy
and an index store, no system call, no lock or GIL shared with the writer; the
memory-ordering argument is in that module); for a writer thread, appended to an in-process
deque (``ring.LocalQueue``: 0.08 µs a put and a take, against 1.0-1.4 µs through the ring; the
control words are in this process's memory at the ring header's indexes, so the writer's code
is the same; no shared memory). A
process-local lock serialises this process's producers into the shared ring (canopen's
notifier thread logs frames during bring-up): uncontended in the cycle, a userspace atomic;
the deque needs it only when full (the wait and the drop count). In ``realtime`` mode
a full ring drops the message and counts it (the loop never waits); in ``lockstep`` mode the
call waits for room, so a lockstep log never loses anything and is byte-identical for
identical input. The ring holds ``queue_size`` messages and ``queue_size`` × 256 bytes
(at least 1 MiB, at most 64 MiB).

Disk side: ``psmc_hil.log.writer_process.DiskWriter`` drains the ring, owns the file (a
``psmc_hil.log.mcapfile.ChunkedMcapFile``: chunks per channel, closed every
``flush_interval_s`` of log time or ``chunk_size`` bytes, each flushed to the OS at once; in
``realtime`` mode the open chunks are also written after ``flush_interval_s`` of wall time
without any message) and feeds the sinks (``psmc_hil.log.sinks``). Where it runs
(``psmc_hil.log.writer_host``; the code is the same):

- ``realtime``: in a process of its own (a fork of a forkserver), so neither its GIL nor its
  work can hold the loop up;
- ``lockstep``: in a thread of this process. The loop waits for the writer there anyway (the
  deterministic barrier below), nothing is timed, and a process per run is not affordable:
  measured on this 2-core machine under load, the first writer process of a gateway process
  costs 0.9–1.4 s (the forkserver's start and imports), each further one 33–50 ms to open
  and 7–12 ms to close, against 0.6–6 ms and 1–2 ms for the thread; with ~1000 lockstep runs
  in the test suite and ~70 CLI runs, that is minutes (``writer="process"`` forces the
  process, e.g. to compare: the logs are byte-identical);
- a stream (it cannot cross to another process) and a daemonic process (it may have no
  children, e.g. a Dask worker): a thread.

A ``kill -9`` of a real-time gateway: the writer sees its pipe close, writes what the ring holds
plus an ERROR event saying so, and finishes the file (nothing lost). A ``kill -9`` of both
(or of the writer, or of a lockstep gateway) loses the open chunks and the ring: at most
``flush_interval_s`` plus the writer's lag (a few ms) of log time.

A write error (full disk, I/O error) stops the writing: the file is cut back to the end of
its last complete record (readable by the salvaging reader), :attr:`McapLogger.failed`
becomes true and the error is kept for :meth:`McapLogger.close`; the loop turns ``failed``
into a safe stop (``log_failed``). Bound: data is written when its chunk closes, at most
``flush_interval_s`` of log time after the chunk's first message, so the loop sees a failure
within 2 × ``flush_interval_s`` of log time of the first message that could not be written:
in ``lockstep`` exactly so (at each ``flush_interval_s`` of state log time the loop waits
until the writer has handled everything in the ring: the failure point is deterministic), in
``realtime`` plus the writer's lag behind the loop (milliseconds; the loop never waits).
A writer process that dies is the same trip: the loop looks at it (one poll of its
sentinel) at each ``flush_interval_s`` of state log time, so within the same bound.
Nothing here raises into the loop thread after construction except a programming error (a
record that does not fit the layout).
"""

from __future__ import annotations

import json
import os
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import TracebackType
from typing import IO, Any, Final, Literal

import can

from psmc_hil.errors import LogWriteError, ParameterError
from psmc_hil.log import ring as shm_ring
from psmc_hil.log.cdr import CdrError, CycleStateEncoder, FrameEncoder
from psmc_hil.log.channels import (
    CHANNEL_EVENTS,
    CHANNEL_RX,
    CHANNEL_STATE,
    CHANNEL_TX,
    TOPICS,
    event_record,
)
from psmc_hil.log.mcapfile import Compression, choose_compression
from psmc_hil.log.records import CycleRecord
from psmc_hil.log.schemas import CycleFlag
from psmc_hil.log.sinks import SinkSpec
from psmc_hil.log.writer_host import ProcessHost, ThreadHost, can_fork_writer
from psmc_hil.log.writer_process import (
    KIND_MESSAGE,
    KIND_METADATA,
    W_CHUNKS,
    W_CLOSE,
    W_DROPS,
    W_DROPS_TOTAL,
    W_FAILED,
    W_FLUSHED,
    W_HANDLED,
    W_HOLD,
    W_LOST,
    WriterResult,
    WriterSettings,
)

__all__ = [
    "CHANNEL_EVENTS",
    "CHANNEL_RX",
    "CHANNEL_STATE",
    "CHANNEL_TX",
    "LogStats",
    "LogWriteError",
    "McapLogger",
    "choose_compression",
]

Mode = Literal["lockstep", "realtime"]
Host = Literal["auto", "process", "thread"]
#: Ring bytes per message of ``queue_size``, and the ring's bounds, bytes.
_RING_BYTES_PER_MESSAGE: Final = 256
_RING_MIN: Final = 1 << 20
_RING_MAX: Final = 64 << 20
#: Lockstep: sleep while waiting for the writer, s; look at the writer's life this often.
_WAIT_S: Final = 0.00005
_LIFE_CHECK_S: Final = 0.05
#: MCAP message sequence numbers are u32 and wrap.
_U32: Final = 0xFFFF_FFFF


@dataclass(frozen=True)
class LogStats:
    """What :meth:`McapLogger.close` reports.

    :param written: messages written per topic.
    :param dropped: messages not written per topic (ring full in real time, after a write
        error, or lost with a writer process that died).
    :param bytes: size of the file, bytes.
    :param chunks: chunks written.
    :param errors: one line per error of the writer (empty when all went well).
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

    :param path: the file to create, or an open binary stream (not closed by the logger;
        written by a thread of this process).
    :param n: Cartesian dimensions of the states. :param m: joints.
    :param channel_name: the CAN channel name, written as every header's frame_id.
    :param mode: ``"lockstep"`` (a full ring waits: deterministic, nothing lost) or
        ``"realtime"`` (a full ring drops and counts).
    :param queue_size: messages the ring holds.
    :param chunk_size: uncompressed bytes after which a chunk closes.
    :param flush_interval_s: log time after which a chunk closes, s (≤ 0.25 keeps the loss
        of a ``kill -9`` ≤ 0.5 s).
    :param metadata: metadata records written at the start, ``{name: {key: value}}``.
    :param compression: ``"auto"``, ``"lz4"``, ``"zstd"`` or ``"none"``
        (:func:`choose_compression`).
    :param log_time_offset_ns: added to every message's MCAP log and publish time, not to
        the stamps in the message data (lockstep: the run's real start, so viewers show
        wall-clock time while the data stay byte-identical; ``psmc_hil.log.mcapfile``).
    :param sinks: opened where the file is written; each gets every channel and every
        written message (``psmc_hil.log.sinks``).
    :param writer: ``"auto"`` (real time: a process; lockstep, a stream or a daemonic
        process: a thread), ``"process"`` or ``"thread"`` (module docstring).
    :param hold_writer: for tests: the writer takes nothing from the ring until
        :meth:`release_writer`.
    :raises LogWriteError: the file cannot be created or its start written, or the writer
        process cannot start.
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
        log_time_offset_ns: int = 0,
        sinks: Sequence[SinkSpec] = (),
        writer: Host = "auto",
        hold_writer: bool = False,
    ) -> None:
        if mode not in ("lockstep", "realtime"):
            raise ParameterError(f"logger mode must be lockstep or realtime, got {mode!r}")
        if queue_size < 1 or chunk_size < 1 or not flush_interval_s > 0:
            raise ParameterError(
                "logger queue_size and chunk_size must be >= 1 and flush_interval_s > 0"
            )
        if not 0 <= log_time_offset_ns < 2**63:
            raise ParameterError(f"log time offset {log_time_offset_ns} ns out of range")
        is_path = isinstance(path, (str, os.PathLike))
        if writer not in ("auto", "process", "thread") or (writer == "process" and not is_path):
            raise ParameterError(f"log writer {writer!r}: auto, process (a path) or thread")
        settings = WriterSettings(
            path=os.fspath(path) if isinstance(path, (str, os.PathLike)) else None,
            codec=choose_compression(compression),
            chunk_size=chunk_size,
            flush_interval_ns=int(flush_interval_s * 1e9),
            log_time_offset_ns=log_time_offset_ns,
            realtime=mode == "realtime",
            metadata={
                name: _checked_metadata(name, data) for name, data in (metadata or {}).items()
            },
            sinks=tuple(sinks),
        )
        self._frames = FrameEncoder(channel_name)
        self._states = CycleStateEncoder(n, m, channel_name)
        self._path = settings.path or "<stream>"
        self._realtime = settings.realtime
        self._seq = {CHANNEL_RX: 0, CHANNEL_TX: 0, CHANNEL_STATE: 0}
        self._dropped = dict.fromkeys(TOPICS, 0)
        self._drops_total = 0
        self._drops_flagged = 0
        self._errors: list[str] = []
        self._failed = False
        self._closing = False
        self._stats: LogStats | None = None
        self._close_lock = threading.Lock()
        #: Serialises this process's producers (module docstring); never shared with the writer.
        self._put_lock = threading.Lock()
        self._barrier_interval_ns = settings.flush_interval_ns
        self._next_barrier_ns: int | None = None
        self._map: shm_ring.RingMap | None = None
        self._ring: shm_ring.RingProducer | shm_ring.LocalQueue
        # The same queue, by its own type: a compiled call of a union's method is a generic one.
        self._local: shm_ring.LocalQueue | None = None
        self._shared: shm_ring.RingProducer | None = None
        self._host: ProcessHost | ThreadHost
        if writer == "process" or (
            writer == "auto" and self._realtime and is_path and can_fork_writer()
        ):
            self._start_process(settings, queue_size, hold_writer)
        else:  # no shared memory: the entries and the words stay in this process
            self._ring = self._local = shm_ring.LocalQueue(queue_size)
            self._ring.words[W_HOLD] = int(hold_writer)
            stream = None if isinstance(path, (str, os.PathLike)) else path
            self._host = ThreadHost(settings, self._ring, stream)
        self._words: Any = self._ring.words

    def _start_process(self, settings: WriterSettings, queue_size: int, hold: bool) -> None:
        """The shared ring and the writer process that drains it.

        :raises LogWriteError: the ring cannot be created, or the process cannot start.
        """
        try:
            fd, capacity = shm_ring.create(
                min(max(queue_size * _RING_BYTES_PER_MESSAGE, _RING_MIN), _RING_MAX)
            )
        except OSError as exc:
            raise LogWriteError(f"cannot create the log ring: {exc.strerror or exc}") from None
        try:
            self._map = shm_ring.map_ring(fd, capacity)
            self._ring = self._shared = shm_ring.RingProducer(self._map, queue_size)
            self._map.words[W_HOLD] = int(hold)
            self._host = ProcessHost(settings, fd, capacity)
        except OSError as exc:
            raise LogWriteError(f"cannot map the log ring: {exc.strerror or exc}") from None
        finally:
            os.close(fd)  # the mappings (and the writer's descriptor) keep the ring

    # ------------------------------------------------------------------ loop side

    @property
    def failed(self) -> bool:
        """True once the writer stopped on an error or died (the loop makes a safe stop).
        RT-safe (a load from shared memory)."""
        return self._failed or self._words[W_FAILED] != 0

    @property
    def dropped(self) -> int:
        """Messages dropped so far on the loop's side. RT-safe."""
        return self._drops_total

    @property
    def pending(self) -> int:
        """Messages in the ring, not yet handed to the file. RT-safe."""
        return 0 if self._stats is not None else self._ring.pending

    @property
    def path(self) -> str:
        """The log file's path (``"<stream>"`` for a stream)."""
        return self._path

    @property
    def writer_pid(self) -> int | None:
        """The writer process's id (None: a thread)."""
        return self._host.pid

    def release_writer(self) -> None:
        """Let a writer held by ``hold_writer`` drain."""
        self._words[W_HOLD] = 0

    def _put(self, kind: int, channel_id: int, t_ns: int, record: bytes) -> bool:
        local = self._local
        if local is not None and local.try_put(kind, channel_id, t_ns, record):
            return True  # a writer thread's deque takes several producers without the lock
        with self._put_lock:
            try:
                if self._try_put(kind, channel_id, t_ns, record):
                    return True
                if not self._realtime and self._wait_for_room(kind, channel_id, t_ns, record):
                    return True
            except ValueError as exc:  # larger than the whole ring
                self._note_error(str(exc))
            self._count_drop(channel_id)
            return False

    def _try_put(self, kind: int, channel_id: int, t_ns: int, record: bytes) -> bool:
        """One put into the queue the writer drains (caller holds the put lock)."""
        local = self._local
        if local is not None:
            return local.try_put(kind, channel_id, t_ns, record)
        assert self._shared is not None
        return self._shared.try_put(kind, channel_id, t_ns, record)

    def _wait_for_room(self, kind: int, channel_id: int, t_ns: int, record: bytes) -> bool:
        """Lockstep: put once the writer has made room; False if it failed or died."""
        last_check = time.monotonic()
        while not self._failed and not self._closing:
            self._host.wake()
            time.sleep(_WAIT_S)
            if self._try_put(kind, channel_id, t_ns, record):
                return True
            if self.failed:
                return False
            if time.monotonic() - last_check >= _LIFE_CHECK_S:
                last_check = time.monotonic()
                self._check_writer()
        return False

    def _count_drop(self, channel_id: int) -> None:
        """Count a message not logged (caller holds the put lock)."""
        if channel_id in self._dropped:
            self._dropped[channel_id] += 1
            self._words[W_DROPS + channel_id] = self._dropped[channel_id]
        self._drops_total += 1
        self._words[W_DROPS_TOTAL] = self._drops_total

    def _check_writer(self) -> None:
        """A writer that is gone is a failed log (one poll: not for every cycle)."""
        if not self._failed and not self._host.alive():
            self._failed = True
            self._note_error(
                f"writing {self._path} failed: the log writer {self._host.how_it_ended()}"
            )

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
        self._put(KIND_MESSAGE, channel_id, t_ns, record)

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
        if self._put(KIND_MESSAGE, CHANNEL_STATE, t_ns, record):
            self._drops_flagged = drops
        barrier = self._next_barrier_ns
        if barrier is None:
            self._next_barrier_ns = t_ns + self._barrier_interval_ns
        elif t_ns >= barrier:
            self._next_barrier_ns = t_ns + self._barrier_interval_ns
            self._check_writer()
            if not self._realtime:
                self._wait_written()

    def _wait_written(self) -> None:
        """Lockstep: wait until the writer has handled everything in the ring (or failed)."""
        last_check = time.monotonic()
        while self._ring.pending and not self.failed:
            self._host.wake()
            time.sleep(_WAIT_S)
            if time.monotonic() - last_check >= _LIFE_CHECK_S:
                last_check = time.monotonic()
                self._check_writer()

    def event(self, level: int, name: str, text: str, t_ns: int) -> None:
        """Log one event on ``/events`` (``rcl_interfaces/msg/Log``; its sequence number is
        the writer's). RT-safe, but encodes strings: keep it off the per-cycle path.

        :param level: a :class:`~psmc_hil.log.schemas.LogLevel` value.
        """
        if self._failed or self._closing:
            self._lost(CHANNEL_EVENTS)
            return
        try:
            record = event_record(0, t_ns, level, name, text)
        except CdrError as exc:
            self._note_error(f"event not encodable at t={t_ns} ns: {exc}")
            self._lost(CHANNEL_EVENTS)
            return
        self._put(KIND_MESSAGE, CHANNEL_EVENTS, t_ns, record)

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Write a metadata record ``name`` (in ring order). Not for the cycle path.

        :raises ParameterError: a key or value is not a string.
        """
        checked = _checked_metadata(name, data)
        if self._failed or self._closing:
            return
        blob = json.dumps([name, checked]).encode()
        with self._put_lock:
            try:
                if self._try_put(KIND_METADATA, 0, 0, blob) or (
                    not self._realtime and self._wait_for_room(KIND_METADATA, 0, 0, blob)
                ):
                    return
            except ValueError as exc:
                self._note_error(f"metadata {name} dropped: {exc}")
                return
        self._note_error(f"metadata {name} dropped: log queue full")

    def _lost(self, channel_id: int) -> None:
        with self._put_lock:
            self._count_drop(channel_id)

    def _note_error(self, text: str) -> None:
        if len(self._errors) < 100:
            self._errors.append(text)

    # ------------------------------------------------------------------ closing

    def close(self) -> LogStats:
        """Write what is in the ring, the summary and the footer; close the file. Idempotent.

        Waits for the writer (not RT-safe). Never raises for I/O problems: they are in the
        returned :attr:`LogStats.errors`.
        """
        with self._close_lock:
            if self._stats is not None:
                return self._stats
            self._closing = True
            self._words[W_HOLD] = 0
            self._words[W_CLOSE] = 1
            self._host.wake()
            result = self._host.finish()
            with self._put_lock:  # no producer from here on
                if result is None:
                    self._check_writer()
                    result = self._result_of_dead_writer()
                for kind, channel_id in self._ring.leftovers():
                    if kind == KIND_MESSAGE:
                        self._count_drop(channel_id)
            self._stats = LogStats(
                written={TOPICS[c]: result.written.get(c, 0) for c in TOPICS},
                dropped={
                    TOPICS[c]: self._dropped[c] + result.lost.get(c, 0) for c in TOPICS
                },
                bytes=result.bytes,
                chunks=result.chunks,
                errors=(*self._errors, *result.errors),
            )
            self._failed = self.failed
            self._words = list(self._words)  # the final values; the mapping goes
            if self._map is not None:
                self._map.close()
            return self._stats

    def _result_of_dead_writer(self) -> WriterResult:
        """What a writer that died had written: the messages of its complete chunks; those it
        had taken from the ring but not yet in a chunk are lost (as the ring's rest)."""
        words = self._words
        written = {c: words[W_FLUSHED + c] for c in TOPICS}
        lost = {c: words[W_LOST + c] + words[W_HANDLED + c] - written[c] for c in TOPICS}
        try:
            size = os.path.getsize(self._path)
        except OSError:
            size = 0
        return WriterResult(written, lost, size, words[W_CHUNKS], [])

    def __enter__(self) -> McapLogger:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def _checked_metadata(name: object, data: Mapping[Any, Any]) -> dict[str, str]:
    # Typed as objects: the values come from callers, and a compiled build checks types.
    checked = {k: v for k, v in data.items() if isinstance(k, str) and isinstance(v, str)}
    if not isinstance(name, str) or len(checked) != len(data):
        raise ParameterError(f"metadata {name!r}: names, keys and values must be strings")
    return checked
