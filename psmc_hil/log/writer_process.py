"""The logger's disk side: drains the shared-memory ring into the MCAP file and the sinks.

:class:`DiskWriter` takes the entries the loop's process put into the ring
(``psmc_hil.log.ring``), writes them to a ``psmc_hil.log.mcapfile.ChunkedMcapFile`` and hands
every written message to the sinks (``psmc_hil.log.sinks``). It runs in a process of its own
(:func:`serve`, started by ``psmc_hil.log.writer.McapLogger``) or, where no process can be
started, in a thread of the loop's process: the same code either way.

Its imports are the minimum the file needs (mcap, numpy, the codecs, the CDR encoders): a
forkserver preloads this module once per gateway process, and each run's writer is a fork of it.

What it tells the loop's process goes through the ring's consumer words (no syscall on the
loop's side): ``W_FAILED`` once a write failed, and after every batch the messages handled,
in complete chunks on disk and lost, per channel, the chunks and the bytes of complete
records, then the ring's tail. The loop's process tells it through the producer words:
``W_CLOSE`` (drain, finish the file, end), ``W_HOLD`` (tests: drain nothing yet) and the drop
counters of the loop's side, which it reports in a WARN event once the ring has drained.

The ``/events`` sequence numbers are assigned here, in file order, since the writer adds
events of its own (the drop reports, a sink that failed, a gateway that died).

A writer whose gateway died (``kill -9``; :func:`serve` sees the end of its pipe) drains what
the gateway put into the ring, logs an ERROR event saying so, finishes the file (summary and
footer: a complete file that says how it ended, rather than a truncated one) and exits.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from typing import IO, Any, Final, Protocol

from psmc_hil import __version__
from psmc_hil.errors import LogWriteError
from psmc_hil.log import schemas
from psmc_hil.log.cdr import RECORD_PREFIX_SIZE
from psmc_hil.log.channels import (
    CHANNEL_EVENTS,
    CHANNELS,
    SEQUENCE_COLUMNS,
    TOPICS,
    event_record,
)
from psmc_hil.log.mcapfile import ChunkedMcapFile
from psmc_hil.log.ring import LocalQueue, RingConsumer, RingCorrupt, map_ring
from psmc_hil.log.schemas import LogLevel
from psmc_hil.log.sinks import RecordSink, SinkSpec

#: Ring entry kinds.
KIND_MESSAGE: Final = 0
KIND_METADATA: Final = 1
#: Producer words (``psmc_hil.log.ring.PRODUCER_WORDS``): close request, hold (tests),
#: drops in total, drops per channel (``W_DROPS + channel id``).
W_CLOSE: Final = 2
W_HOLD: Final = 3
W_DROPS_TOTAL: Final = 4
W_DROPS: Final = 8
#: Consumer words (``psmc_hil.log.ring.CONSUMER_WORDS``): failed, chunks, bytes of complete
#: records, and per channel (``+ channel id``): handled, in complete chunks, lost.
W_FAILED: Final = 18
W_CHUNKS: Final = 19
W_BYTES: Final = 20
W_HANDLED: Final = 24
W_FLUSHED: Final = 32
W_LOST: Final = 40
#: Entries handled before the counters and the tail are published.
_BATCH: Final = 256
#: A writer process's sleep when the ring is empty, s (it is woken by nothing else).
POLL_S: Final = 0.0005
_U32: Final = 0xFFFF_FFFF


@dataclass(frozen=True)
class WriterSettings:
    """What the disk side needs (picklable: it crosses to the writer's process).

    :param path: the log file (None: the stream given to :class:`DiskWriter`).
    :param codec: chunk compression (``psmc_hil.log.mcapfile.choose_compression``).
    :param chunk_size: uncompressed bytes after which a chunk closes.
    :param flush_interval_ns: log time after which a chunk closes, ns; in real time also the
        wall time without messages after which the open chunks are written.
    :param log_time_offset_ns: added to every message's log time (``mcapfile``).
    :param realtime: real-time mode (the idle flush above).
    :param metadata: metadata records written at the start.
    :param sinks: opened by the writer, fed every written message.
    """

    path: str | None
    codec: str
    chunk_size: int
    flush_interval_ns: int
    log_time_offset_ns: int
    realtime: bool
    metadata: dict[str, dict[str, str]]
    sinks: tuple[SinkSpec, ...] = field(default=())


@dataclass
class WriterResult:
    """What the writer reports when it ends (per channel id)."""

    written: dict[int, int]
    lost: dict[int, int]
    bytes: int
    chunks: int
    errors: list[str]


class DiskWriter:
    """Writes the ring's entries to the file and the sinks (module docstring). One thread.

    :param settings: the file's settings.
    :param ring: where the entries and the control words come from: the shared ring's
        consumer (a writer process) or a :class:`~psmc_hil.log.ring.LocalQueue` (a thread).
    :param stream: the stream to write when ``settings.path`` is None (not closed here).
    :raises LogWriteError: the file cannot be created or its start written.
    """

    def __init__(
        self,
        settings: WriterSettings,
        ring: RingConsumer | LocalQueue,
        stream: IO[bytes] | None = None,
    ) -> None:
        self._settings = settings
        self._ring = ring
        self._words = ring.words
        self._path = settings.path or "<stream>"
        self._handled = dict.fromkeys(TOPICS, 0)
        self._lost = dict.fromkeys(TOPICS, 0)
        self._errors: list[str] = []
        self._failed = False
        self._corrupt = False
        self._event_seq = 0
        self._reported = 0
        try:
            if settings.path is not None:
                stream = open(settings.path, "wb")  # noqa: SIM115 - owned by ChunkedMcapFile
        except OSError as exc:
            raise LogWriteError(f"cannot create log {self._path}: {exc.strerror or exc}") from None
        assert stream is not None
        self._file = ChunkedMcapFile(
            stream,
            settings.codec,
            settings.chunk_size,
            settings.flush_interval_ns,
            owns_stream=settings.path is not None,
            log_time_offset_ns=settings.log_time_offset_ns,
        )
        try:
            self._write_start()
        except OSError as exc:
            self._file.close_stream()
            raise LogWriteError(f"cannot write log {self._path}: {exc.strerror or exc}") from None
        self._sinks: list[RecordSink] = []
        for spec in settings.sinks:
            self._open_sink(spec)

    def _write_start(self) -> None:
        self._file.start("ros2", f"psmc-hil/{__version__}")
        ids = {
            name: self._file.add_schema(name, schemas.SCHEMA_ENCODING, text)
            for name, text in schemas.SCHEMAS.items()
        }
        for channel_id, (topic, schema) in CHANNELS.items():
            self._file.add_channel(channel_id, topic, schemas.MESSAGE_ENCODING, ids[schema])
        for name, data in self._settings.metadata.items():
            self._file.add_metadata(name, data)

    # ------------------------------------------------------------------ sinks

    def _open_sink(self, spec: SinkSpec) -> None:
        sink: RecordSink | None = None
        try:
            sink = spec.open()
            for channel_id, (topic, schema) in CHANNELS.items():
                sink.channel(
                    channel_id,
                    topic,
                    schemas.MESSAGE_ENCODING,
                    schema,
                    schemas.SCHEMA_ENCODING,
                    schemas.SCHEMAS[schema].encode(),
                )
        except Exception as exc:
            self._sink_failed(sink, spec, exc)
            return
        self._sinks.append(sink)

    def _feed_sinks(self, channel_id: int, t_ns: int, record: bytes) -> None:
        log_time = t_ns + self._settings.log_time_offset_ns
        data = record[RECORD_PREFIX_SIZE:]
        for sink in list(self._sinks):
            try:
                sink.message(channel_id, log_time, data)
            except Exception as exc:
                self._sinks.remove(sink)
                self._sink_failed(sink, sink, exc)

    def _sink_failed(self, sink: RecordSink | None, what: object, exc: Exception) -> None:
        if sink is not None:
            with contextlib.suppress(Exception):
                sink.close()
        self._own_event(
            LogLevel.WARN,
            f"sink {type(what).__name__} failed and was dropped: {type(exc).__name__}: {exc}",
        )

    def _close_sinks(self) -> None:
        for sink in self._sinks:
            with contextlib.suppress(Exception):
                sink.close()
        self._sinks = []

    # ------------------------------------------------------------------ the ring

    def run(
        self, orphaned: Callable[[], bool], idle: Callable[[], object] = lambda: time.sleep(POLL_S)
    ) -> WriterResult:
        """Drain until the loop's side asks to close (or ``orphaned()``); finish the file.
        ``idle()`` waits while there is nothing to do (a thread host's waits end early when
        the loop wakes it)."""
        words = self._words
        idle_since = time.monotonic()
        idle_s = self._settings.flush_interval_ns / 1e9
        gone = False
        while True:
            if words[W_HOLD] and not words[W_CLOSE]:
                idle()
                continue
            handled = self._drain(_BATCH)
            if handled:
                idle_since = time.monotonic()
                if handled == _BATCH:
                    time.sleep(0)  # a thread host: hand the GIL to the loop's thread
                continue
            if words[W_CLOSE]:
                break
            if orphaned():
                gone = True
                break
            if self._settings.realtime and time.monotonic() - idle_since >= idle_s:
                if not self._failed:
                    self._guarded(self._file.close_open_chunks)
                    self._publish()
                idle_since = time.monotonic()
            idle()
        while self._drain(_BATCH):  # put after the close request, or before the gateway died
            pass
        if gone:
            self._own_event(
                LogLevel.ERROR,
                "the gateway process ended without closing the log (killed?): the writer "
                "wrote what it had been given and closed the file",
            )
        if not self._failed:
            self._report_drops()
            self._guarded(self._file.finish)
        self._file.close_stream()
        self._close_sinks()
        self._publish()
        return WriterResult(
            written=dict(self._handled),
            lost=dict(self._lost),
            bytes=self._file.good_offset,
            chunks=self._file.chunks,
            errors=self._errors,
        )

    def _drain(self, limit: int) -> int:
        """Handle up to ``limit`` entries, then publish; the number handled."""
        ring = self._ring
        if self._corrupt:
            return 0
        try:
            entries: Sequence[tuple[int, int, int, bytes | memoryview]] = ring.take_many(limit)
        except RingCorrupt as exc:  # nothing after it can be trusted: stop taking
            self._corrupt = True
            self._fail(exc)
            return 0
        message = self._message
        for kind, channel_id, t_ns, data in entries:
            if kind == KIND_MESSAGE:
                message(channel_id, t_ns, data)
            elif not self._failed:
                self._metadata(data)
        handled = len(entries)
        if handled:
            self._publish()
            if ring.empty:
                self._report_drops()
        return handled

    def _metadata(self, blob: bytes | memoryview) -> None:
        name, data = json.loads(bytes(blob))
        try:
            self._file.add_metadata(name, data)
        except Exception as exc:
            self._fail(exc)

    def _message(self, channel_id: int, t_ns: int, data: bytes | memoryview) -> None:
        """Write one record (``data``: a view of the ring is copied here, once, for the file;
        a message not written is only counted)."""
        if self._failed or channel_id not in self._handled:
            self._lost[channel_id] = self._lost.get(channel_id, 0) + 1
            return
        if channel_id == CHANNEL_EVENTS:
            self._event_seq = (self._event_seq + 1) & _U32
            record = b"".join(
                (
                    data[: SEQUENCE_COLUMNS.start],
                    self._event_seq.to_bytes(4, "little"),
                    data[SEQUENCE_COLUMNS.stop :],
                )
            )
        else:  # a view of the ring is copied; a writer thread's bytes are kept as they are
            record = data if isinstance(data, bytes) else bytes(data)
        try:
            self._file.add_message(channel_id, t_ns, record)
        except Exception as exc:  # the loop must never see the writer die
            self._fail(exc)
            self._lost[channel_id] += 1
            return
        self._handled[channel_id] += 1
        if self._sinks:
            self._feed_sinks(channel_id, t_ns, record)

    def _own_event(self, level: int, text: str) -> None:
        """An event of the writer itself, at the last log time."""
        if self._failed:
            return
        t_ns = self._file.last_log_time
        self._message(CHANNEL_EVENTS, t_ns, event_record(0, t_ns, level, "logger", text))

    def _report_drops(self) -> None:
        """A WARN event about the loop side's drops since the last report."""
        words = self._words
        total = words[W_DROPS_TOTAL]
        if total == self._reported or self._failed:
            return
        per_topic = ", ".join(
            f"{topic} {words[W_DROPS + c]}" for c, topic in TOPICS.items() if words[W_DROPS + c]
        )
        self._own_event(
            LogLevel.WARN,
            f"log queue overflow: {total - self._reported} messages dropped "
            f"({per_topic} in total)",
        )
        self._reported = total

    def _publish(self) -> None:
        """Counters first, then the tail (the loop's side reads them in that order)."""
        words = self._words
        flushed = self._file.message_counts
        for channel_id in TOPICS:
            words[W_HANDLED + channel_id] = self._handled[channel_id]
            words[W_FLUSHED + channel_id] = flushed.get(channel_id, 0)
            words[W_LOST + channel_id] = self._lost[channel_id]
        words[W_CHUNKS] = self._file.chunks
        words[W_BYTES] = self._file.good_offset
        self._ring.release()

    def _guarded(self, action: Callable[[], Any]) -> bool:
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
        if len(self._errors) < 100:
            self._errors.append(f"writing {self._path} failed: {what}")
        self._failed = True
        self._words[W_FAILED] = 1  # before the tail moves past the entry that failed
        self._file.cut_back()


class InheritedFd(Protocol):
    """A file descriptor sent along with a process's arguments (``multiprocessing``)."""

    def detach(self) -> int:
        """The descriptor, now this process's."""


def inherited_fd(fd: InheritedFd) -> int:
    """Unpickling the ring's descriptor in the writer's process (``writer_host.RingFd``)."""
    return fd.detach()


def serve(settings: WriterSettings, ring_fd: int, capacity: int, conn: Connection) -> None:
    """The writer process: map the ring (its descriptor came with the arguments, and is
    closed once mapped), start the file, say so on ``conn``, drain until closed or orphaned,
    send the :class:`WriterResult`.

    SIGINT and SIGTERM are ignored: a Ctrl-C reaches the whole process group, and the
    gateway turns it into a stop that closes the log; a gateway that dies is noticed on
    ``conn`` (module docstring).
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    try:
        ring = map_ring(ring_fd, capacity)
    except OSError as exc:
        conn.send(("failed", f"cannot map the log ring: {exc.strerror or exc}"))
        return
    finally:
        os.close(ring_fd)
    try:
        writer = DiskWriter(settings, RingConsumer(ring))
    except LogWriteError as exc:
        conn.send(("failed", str(exc)))
        return
    with contextlib.suppress(OSError):  # a gateway gone already: run() sees it as orphaned
        conn.send(("started", None))

    def orphaned() -> bool:
        try:
            return conn.poll(0)  # nothing is ever sent this way: readable means closed
        except OSError:
            return True

    result = writer.run(orphaned)
    with contextlib.suppress(OSError):
        conn.send(("done", result))
