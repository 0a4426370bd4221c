"""``psmc-hil replay --repair``: a complete, indexed MCAP file from a torn or damaged one.

A ``kill -9``'d run leaves a log without its summary section; ``mcap``'s indexed
(seeking) reader and Foxglove refuse it. The repair reads the file with the salvaging
scan of ``psmc_hil.replay.scan`` (the same chunks the replay reads: CRC-checked, resync
after damage, the summary's chunk index where one is intact) and writes every message of
every intact chunk, with the schemas, channels and metadata, through ``mcap``'s own
:class:`mcap.writer.Writer`, so the result has chunk and message indexes, statistics and
summary offsets. Log times, publish times, sequence numbers and message data are copied
unchanged; channel and schema ids may be renumbered. A chunk whose records do not all
parse is left out whole, as the replay leaves it out.

The output is written to a temporary file next to ``out`` and renamed over it only when
complete, so a failed repair leaves nothing behind (and an existing ``out``, under
``--force``, intact).
"""

from __future__ import annotations

import os
import struct
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from mcap.writer import CompressionType, Writer

from psmc_hil.log.cdr import OPCODE_MESSAGE
from psmc_hil.log.mcapfile import choose_compression
from psmc_hil.replay.logdata import LogReadError
from psmc_hil.replay.scan import (
    I_CHUNK,
    I_END,
    I_LOST,
    I_RECORD,
    MCAP_MAGIC,
    OP_CHANNEL,
    OP_METADATA,
    OP_SCHEMA,
    chunk_index,
    read_summary,
    scan,
)
from psmc_hil.replay.walk import mcap_string, mcap_string_map

_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_U64 = struct.Struct("<Q")
_U32 = struct.Struct("<I")
_U16 = struct.Struct("<H")
_PARSE_ERRORS = (struct.error, ValueError, IndexError, UnicodeDecodeError)
_CODECS = {"lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD, "": CompressionType.NONE}


@dataclass
class RepairResult:
    """What :func:`repair` wrote and what it could not.

    :param messages: messages written per topic.
    :param chunks_read: intact chunks copied. :param chunks_lost: chunks left out
        (damaged, undecodable, or with a codec that is not installed).
    :param bytes_lost: bytes of the input that held no readable record.
    :param truncated: the input ended before its DataEnd/footer.
    :param orphans: messages left out because their channel record is missing.
    :param records_lost: damaged records outside chunks (schema, channel, metadata) left out.
    """

    messages: dict[str, int] = field(default_factory=dict)
    chunks_read: int = 0
    chunks_lost: int = 0
    bytes_lost: int = 0
    truncated: bool = False
    orphans: int = 0
    records_lost: int = 0

    def describe(self) -> str:
        """One line: ``12345 messages in 40 chunks; lost: 1 chunk, 0.5 kB; input truncated``."""
        total = sum(self.messages.values())
        parts = [f"{total} messages from {self.chunks_read} chunks"]
        lost = []
        if self.chunks_lost:
            lost.append(f"{self.chunks_lost} chunk{'s' * (self.chunks_lost != 1)}")
        if self.bytes_lost:
            lost.append(f"{self.bytes_lost / 1000:.1f} kB unreadable")
        if self.orphans:
            lost.append(f"{self.orphans} messages of unknown channels")
        if self.records_lost:
            lost.append(f"{self.records_lost} damaged schema/channel/metadata records")
        if lost:
            parts.append("lost: " + ", ".join(lost))
        if self.truncated:
            parts.append("input truncated (its end is missing)")
        return "; ".join(parts)


class _Copier:
    """Schemas, channels, metadata and messages read from the input, written to ``writer``."""

    def __init__(self, writer: Writer, result: RepairResult) -> None:
        self._writer = writer
        self._result = result
        self._schemas: dict[int, int] = {}  # input schema id -> output schema id
        self._channels: dict[int, tuple[int, str]] = {}  # input id -> (output id, topic)
        self._metadata: set[tuple[str, tuple[tuple[str, str], ...]]] = set()

    def record(self, opcode: int, body: bytes) -> None:
        """A Schema, Channel or Metadata record (top level or in a chunk).

        :raises ValueError, struct.error: the record does not parse.
        """
        if opcode == OP_SCHEMA:
            (schema_id,) = _U16.unpack_from(body, 0)
            name, pos = mcap_string(body, 2)
            encoding, pos = mcap_string(body, pos)
            (length,) = _U32.unpack_from(body, pos)
            data = body[pos + 4 : pos + 4 + length]
            if len(data) != length:
                raise ValueError("schema data runs past its record")
            if schema_id not in self._schemas:
                self._schemas[schema_id] = self._writer.register_schema(name, encoding, data)
        elif opcode == OP_CHANNEL:
            channel_id, schema_id = struct.unpack_from("<HH", body, 0)
            topic, pos = mcap_string(body, 4)
            encoding, pos = mcap_string(body, pos)
            metadata = mcap_string_map(body, pos)
            if channel_id not in self._channels:
                out_id = self._writer.register_channel(
                    topic, encoding, self._schemas.get(schema_id, 0), metadata
                )
                self._channels[channel_id] = (out_id, topic)
        elif opcode == OP_METADATA:
            name, pos = mcap_string(body, 0)
            entries = mcap_string_map(body, pos)
            key = (name, tuple(sorted(entries.items())))
            if key not in self._metadata:  # the summary may repeat what the data section has
                self._metadata.add(key)
                self._writer.add_metadata(name, entries)

    def chunk(self, records: bytes) -> bool:
        """The records of one decompressed chunk; False (nothing written) when they do not
        all parse."""
        parsed: list[tuple[int, bytes]] = []
        pos, end = 0, len(records)
        try:
            while pos < end:
                opcode = records[pos]
                (length,) = _U64.unpack_from(records, pos + 1)
                body_end = pos + 9 + length
                if body_end > end or (opcode == OPCODE_MESSAGE and length < _MESSAGE_HEAD.size):
                    return False
                parsed.append((opcode, records[pos + 9 : body_end]))
                pos = body_end
            for opcode, body in parsed:
                if opcode in (OP_SCHEMA, OP_CHANNEL, OP_METADATA):
                    self.record(opcode, body)
        except _PARSE_ERRORS:
            return False
        for opcode, body in parsed:
            if opcode == OPCODE_MESSAGE:
                self.message(body)
        return True

    def message(self, body: bytes) -> None:
        """One Message record body."""
        channel_id, sequence, log_time, publish_time = _MESSAGE_HEAD.unpack_from(body, 0)
        found = self._channels.get(channel_id)
        if found is None:
            self._result.orphans += 1
            return
        out_id, topic = found
        self._writer.add_message(
            out_id, log_time, body[_MESSAGE_HEAD.size :], publish_time, sequence
        )
        messages = self._result.messages
        messages[topic] = messages.get(topic, 0) + 1


def repair(source: str | os.PathLike[str], out: str | os.PathLike[str]) -> RepairResult:
    """Write a complete, indexed copy of the readable part of ``source`` to ``out``.

    ``out`` is replaced only when the copy is complete (module docstring); the caller
    decides whether an existing ``out`` may be replaced.

    :raises LogReadError: ``source`` is missing, unreadable, not MCAP, or holds no
        readable message (``out`` is then left as it was).
    :raises OSError: ``out`` cannot be written.
    """
    name = os.fspath(source)
    try:
        handle = open(name, "rb")  # noqa: SIM115 - closed below
    except OSError as exc:
        raise LogReadError(f"{name}: cannot open: {exc.strerror or exc}") from None
    target = Path(out)
    with handle:
        size = os.fstat(handle.fileno()).st_size
        if handle.read(8) != MCAP_MAGIC:
            raise LogReadError(f"{name}: not an MCAP file (bad magic)")
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", dir=target.parent or ".")
        try:
            with os.fdopen(fd, "wb") as stream:
                result = _copy(handle, size, stream)
            if not result.messages:
                raise LogReadError(f"{name}: no readable message; nothing written")
            os.replace(tmp, target)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    return result


def _copy(f: IO[bytes], size: int, stream: IO[bytes]) -> RepairResult:
    result = RepairResult()
    writer = Writer(stream, chunk_size=512 * 1024, compression=_CODECS[choose_compression("auto")])
    writer.start("ros2", "psmc-hil replay --repair")
    copier = _Copier(writer, result)
    summary, data_end, _problem = read_summary(f, size)
    index: Any = None
    if summary is not None:
        try:
            index = chunk_index(summary, data_end)
        except _PARSE_ERRORS:
            index, data_end = None, 0
    for item in scan(f, size, index, data_end or None):
        kind = item[0]
        if kind == I_CHUNK:
            _pos, length, _start, _end, status, payload = item[1:]
            if status == "ok" and copier.chunk(payload):
                result.chunks_read += 1
            else:
                result.chunks_lost += 1
                result.bytes_lost += 9 + length
        elif kind == I_RECORD:
            opcode, body = item[1], item[2]
            try:
                if opcode == OPCODE_MESSAGE:
                    copier.message(body)
                else:
                    copier.record(opcode, body)
            except _PARSE_ERRORS:
                result.records_lost += 1
        elif kind == I_LOST and (item[3] or item[4] or not index):  # else: indexes only
            result.bytes_lost += item[2]
            result.chunks_lost += len(item[3])
        elif kind == I_END:
            result.truncated = not item[1]
    writer.finish()
    return result
