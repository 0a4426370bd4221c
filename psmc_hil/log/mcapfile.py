"""A chunked MCAP file assembled from ready-made Message records (the logger's disk side).

``mcap.writer.Writer`` spends about 9 µs of Python per message (a dataclass, a
``BytesIO`` write and a message-index tuple each, measured here), which alone would
take half of the time budget of a lockstep run at 10× real time. The logger's messages
arrive as complete MCAP Message records already (``psmc_hil.log.cdr`` packs them in one
``struct.pack``), so this module only joins them into chunks; every other record
(header, schemas, channels, metadata, chunk, indexes, statistics, footer) is written
with ``mcap.records``, so the result is plain MCAP that ``mcap``'s readers validate.

Layout choices:

- Schemas and channels are written at the top level, right after the header, not inside
  the first chunk, so a damaged first chunk does not take the channel definitions along.
- One open chunk per channel: each chunk holds records of one channel and one fixed size,
  which the reader slices with numpy (``psmc_hil.replay.reader``).
- A chunk closes when it holds ``chunk_size`` bytes, or when a message arrives whose log
  time is ``flush_interval`` or more past the first message of any open chunk (checked on
  every message, so the chunk boundaries depend on the log alone, never on thread timing).
- ``log_time_offset_ns`` is added to every message's log and publish time (in the records,
  the chunk and message indexes and the statistics) when its chunk is written, never to the
  header stamps inside the message data: a lockstep run's log times read as wall-clock time
  from the run's real start while its message data stay byte-identical from run to run.
  Chunk boundaries are decided on the times before the offset.
- Every chunk is written and flushed to the OS at once, so a killed process loses only the
  open chunks. The offset of the end of the last complete record is kept: after a failed
  write the file is cut back to it and stays readable.
"""

from __future__ import annotations

import contextlib
import zlib
from collections.abc import Mapping
from typing import IO, Any, Literal

import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.writer import MCAP0_MAGIC

from psmc_hil.errors import ParameterError

try:
    import lz4.frame as _lz4
except ImportError:  # optional
    _lz4 = None
try:
    import zstandard as _zstd
except ImportError:  # optional
    _zstd = None  # type: ignore[assignment]

Compression = Literal["auto", "lz4", "zstd", "none"]
#: A log time after every real one (no open chunk to expire).
_NEVER = 2**64
#: Byte columns of a Message record's log time and publish time (after opcode, length,
#: channel id and sequence).
_TIME_COLUMNS = np.arange(15, 31, dtype=np.intp)


def choose_compression(requested: Compression) -> str:
    """The chunk compression to use: ``"lz4"``, ``"zstd"`` or ``""`` (none).

    ``auto`` takes lz4 when the optional package is installed (it compresses and, above
    all, decompresses several times faster than zstd, and replaying an hour of log is
    bound by decompression), else zstd, else none.

    :raises ParameterError: the requested codec's package is not installed, or unknown.
    """
    if requested == "auto":
        return "lz4" if _lz4 is not None else "zstd" if _zstd is not None else ""
    if requested == "lz4":
        if _lz4 is None:
            raise ParameterError("log compression lz4 requested but the lz4 package is missing")
        return "lz4"
    if requested == "zstd":
        if _zstd is None:
            raise ParameterError(
                "log compression zstd requested but the zstandard package is missing"
            )
        return "zstd"
    if requested == "none":
        return ""
    raise ParameterError(f"unknown log compression {requested!r} (auto, lz4, zstd, none)")


def _compress(codec: str, data: bytes) -> bytes:
    if codec == "lz4":
        return bytes(_lz4.compress(data))
    if codec == "zstd":
        return bytes(_zstd.compress(data, 1))
    return data


class _OpenChunk:
    """The records of one channel's chunk being built, with its message index."""

    __slots__ = ("channel_id", "end", "offsets", "parts", "size", "start", "times")

    def __init__(self, channel_id: int) -> None:
        self.channel_id = channel_id
        self.parts: list[bytes] = []
        self.times: list[int] = []
        self.offsets: list[int] = []
        self.size = self.start = self.end = 0

    def reset(self) -> None:
        """Empty again, after the chunk was written."""
        self.parts = []
        self.times = []
        self.offsets = []
        self.size = self.start = self.end = 0


class ChunkedMcapFile:
    """An MCAP file written record by record, from one thread (module docstring).

    :param stream: where to write (binary, writable; seekable for :meth:`cut_back`).
    :param codec: ``"lz4"``, ``"zstd"`` or ``""`` (:func:`choose_compression`).
    :param chunk_size: uncompressed bytes after which a chunk closes.
    :param flush_interval_ns: log time after which an open chunk closes, ns.
    :param owns_stream: :meth:`close_stream` closes it.
    :param log_time_offset_ns: added to every message's log and publish time (module
        docstring), ns.
    """

    def __init__(
        self,
        stream: IO[bytes],
        codec: str,
        chunk_size: int,
        flush_interval_ns: int,
        *,
        owns_stream: bool,
        log_time_offset_ns: int = 0,
    ) -> None:
        self._offset = log_time_offset_ns
        self._stream = stream
        self._owns_stream = owns_stream
        self._codec = codec
        self._chunk_size = chunk_size
        self._interval = flush_interval_ns
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: dict[int, int] = {}
        self._first_time: int | None = None
        self._last_time = 0
        self._open: dict[int, _OpenChunk] = {}
        self._deadline = _NEVER  # earliest log time at which an open chunk expires
        #: bytes of complete records in the file.
        self.good_offset = 0
        #: chunks written.
        self.chunks = 0
        #: log time of the last message added, ns.
        self.last_log_time = 0

    @property
    def message_counts(self) -> dict[int, int]:
        """Messages in the chunks written so far, per channel id."""
        return self._counts

    def _emit(self, data: bytes) -> None:
        self._stream.write(data)
        self._stream.flush()
        self.good_offset += len(data)

    def start(self, profile: str, library: str) -> None:
        """Magic and Header record.

        :raises OSError: from the stream.
        """
        rb = RecordBuilder()
        Header(profile, library).write(rb)
        self._emit(MCAP0_MAGIC + rb.end())

    def add_schema(self, name: str, encoding: str, text: str) -> int:
        """A Schema record; returns its id (1, 2, ...).

        :raises OSError: from the stream.
        """
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=text.encode())
        rb = RecordBuilder()
        schema.write(rb)
        self._emit(rb.end())
        self._schemas.append(schema)
        return schema.id

    def add_channel(self, channel_id: int, topic: str, encoding: str, schema_id: int) -> None:
        """A Channel record.

        :raises OSError: from the stream.
        """
        channel = Channel(
            id=channel_id,
            topic=topic,
            message_encoding=encoding,
            schema_id=schema_id,
            metadata={},
        )
        rb = RecordBuilder()
        channel.write(rb)
        self._emit(rb.end())
        self._channels.append(channel)
        self._open[channel_id] = _OpenChunk(channel_id)

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """A Metadata record (indexed in the summary).

        :raises OSError: from the stream.
        """
        offset = self.good_offset
        rb = RecordBuilder()
        Metadata(name=name, metadata=dict(data)).write(rb)
        blob = rb.end()
        self._emit(blob)
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=len(blob), name=name))

    def add_message(self, channel_id: int, t_ns: int, record: bytes) -> None:
        """Append one complete MCAP Message record of a registered channel.

        :raises OSError: from the stream, when a chunk is written.
        :raises KeyError: the channel was not registered.
        """
        if t_ns >= self._deadline:
            self._close_expired(t_ns)
        chunk = self._open[channel_id]
        if chunk.parts:
            if t_ns < chunk.start:
                chunk.start = t_ns
            elif t_ns > chunk.end:
                chunk.end = t_ns
        else:
            chunk.start = chunk.end = t_ns
            expiry = t_ns + self._interval
            if expiry < self._deadline:
                self._deadline = expiry
        chunk.times.append(t_ns)
        chunk.offsets.append(chunk.size)
        chunk.parts.append(record)
        chunk.size += len(record)
        self.last_log_time = t_ns
        if chunk.size >= self._chunk_size:
            self._write_chunk(chunk)
            self._update_deadline()

    def _close_expired(self, t_ns: int) -> None:
        for chunk in self._open.values():
            if chunk.parts and chunk.start + self._interval <= t_ns:
                self._write_chunk(chunk)
        self._update_deadline()

    def _update_deadline(self) -> None:
        starts = [c.start for c in self._open.values() if c.parts]
        self._deadline = min(starts) + self._interval if starts else _NEVER

    def close_open_chunks(self) -> None:
        """Write every open chunk now.

        :raises OSError: from the stream.
        """
        for chunk in self._open.values():
            if chunk.parts:
                self._write_chunk(chunk)
        self._deadline = _NEVER

    def _write_chunk(self, chunk: _OpenChunk) -> None:
        records = b"".join(chunk.parts)
        offset = self._offset
        if offset:
            records = _shifted(records, chunk.offsets, offset)
        start, end = chunk.start + offset, chunk.end + offset
        data = _compress(self._codec, records)
        rb = RecordBuilder()
        Chunk(
            compression=self._codec,
            data=data,
            message_start_time=start,
            message_end_time=end,
            uncompressed_crc=zlib.crc32(records),
            uncompressed_size=len(records),
        ).write(rb)
        chunk_blob = rb.end()
        chunk_offset = self.good_offset
        index_blob = _message_index(chunk.channel_id, chunk.times, chunk.offsets, offset)
        self._emit(chunk_blob + index_blob)
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=start,
                message_end_time=end,
                chunk_start_offset=chunk_offset,
                chunk_length=len(chunk_blob),
                message_index_offsets={chunk.channel_id: chunk_offset + len(chunk_blob)},
                message_index_length=len(index_blob),
                compression=self._codec,
                compressed_size=len(data),
                uncompressed_size=len(records),
            )
        )
        self.chunks += 1
        count = len(chunk.times)
        self._counts[chunk.channel_id] = self._counts.get(chunk.channel_id, 0) + count
        if self._first_time is None or start < self._first_time:
            self._first_time = start
        self._last_time = max(self._last_time, end)
        chunk.reset()

    def finish(self) -> None:
        """Close the open chunks; write DataEnd, the summary section and the footer.

        :raises OSError: from the stream.
        """
        self.close_open_chunks()
        rb = RecordBuilder()
        DataEnd(0).write(rb)
        self._emit(rb.end())
        summary_start = self.good_offset
        sb = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: Opcode, records: list[Any]) -> None:
            begin = sb.count
            for record in records:
                record.write(sb)
            if records:
                offsets.append(SummaryOffset(opcode, summary_start + begin, sb.count - begin))

        group(Opcode.SCHEMA, self._schemas)
        group(Opcode.CHANNEL, self._channels)
        stats = Statistics(
            message_count=sum(self._counts.values()),
            schema_count=len(self._schemas),
            channel_count=len(self._channels),
            attachment_count=0,
            metadata_count=len(self._metadata_indexes),
            chunk_count=self.chunks,
            message_start_time=self._first_time or 0,
            message_end_time=self._last_time,
            channel_message_counts=dict(sorted(self._counts.items())),
        )
        group(Opcode.STATISTICS, [stats])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = summary_start + sb.count
        for offset in offsets:
            offset.write(sb)
        summary = sb.end()
        # the footer's CRC covers the summary and the footer's own fields before the CRC
        footer_head = bytes([Opcode.FOOTER]) + (20).to_bytes(8, "little")
        footer_head += summary_start.to_bytes(8, "little")
        footer_head += summary_offset_start.to_bytes(8, "little")
        crc = zlib.crc32(footer_head, zlib.crc32(summary))
        fb = RecordBuilder()
        Footer(summary_start, summary_offset_start, crc).write(fb)
        self._emit(summary + fb.end() + MCAP0_MAGIC)

    def cut_back(self) -> None:
        """After a failed write: drop the partial record (best effort, never raises)."""
        with contextlib.suppress(OSError, ValueError):
            self._stream.seek(self.good_offset)
            self._stream.truncate(self.good_offset)
            self._stream.flush()

    def close_stream(self) -> None:
        """Close the stream if this file owns it (never raises)."""
        if self._owns_stream:
            with contextlib.suppress(OSError, ValueError):
                self._stream.close()


def _shifted(records: bytes, offsets: list[int], offset_ns: int) -> bytes:
    """``records`` with ``offset_ns`` added to the log and publish time of the Message
    records that start at ``offsets`` (one vectorised pass per chunk: a strided view when
    the records have one size, as the gateway's frame and state chunks do)."""
    buf = np.frombuffer(records, dtype=np.uint8).copy()
    count = len(offsets)
    size = len(records) // count
    if size * count == len(records) and size > 31:
        matrix = buf.reshape(count, size)
        # every record of one size: each one's length field says so (then they tile the chunk)
        if bool((matrix[:, 1:9].view("<u8") == size - 9).all()):
            matrix[:, 15:31].view("<u8")[...] += np.uint64(offset_ns)
            return buf.tobytes()
    columns = np.asarray(offsets, dtype=np.intp)[:, None] + _TIME_COLUMNS
    times = np.ascontiguousarray(buf[columns]).view("<u8")
    times += np.uint64(offset_ns)
    buf[columns] = times.view(np.uint8)
    return buf.tobytes()


def _message_index(
    channel_id: int, times: list[int], offsets: list[int], offset_ns: int
) -> bytes:
    """A MessageIndex record (opcode 0x07): channel id, then (log time, offset) pairs."""
    pairs = np.empty((len(times), 2), dtype="<u8")
    pairs[:, 0] = times
    pairs[:, 0] += np.uint64(offset_ns)
    pairs[:, 1] = offsets
    body = pairs.tobytes()
    head = bytes([Opcode.MESSAGE_INDEX]) + (2 + 4 + len(body)).to_bytes(8, "little")
    return head + channel_id.to_bytes(2, "little") + len(body).to_bytes(4, "little") + body
