"""The top-level pass over an MCAP file: record heads checked, chunks opened, resync.

:func:`scan` yields the file's top-level records in order, from offset 8 (after the
magic), without seeking back. Each record's head is checked (:func:`plausible`) before
its body is read: a known opcode, inside the file, and for a Chunk or MessageIndex,
lengths that agree with each other, so that a damaged length neither makes the reader
skip the rest of the file nor allocate it. A record that fails makes the scan resume at
the next chunk the summary's chunk index knows (when the file has an intact summary,
:func:`read_summary` and :func:`chunk_index`), else search forward for the next intact
chunk (:func:`resync`); the bytes jumped over are reported as lost, with the time span
the index gives for the chunks in them. Chunks are decompressed and their
CRC checked here (:func:`open_chunk`); parsing their records is ``psmc_hil.replay.walk``'s
job. A prefetch thread for this part measured slower here: the GIL hand-overs cost more
than the overlap of decompression with parsing gains.
"""

from __future__ import annotations

import bisect
import struct
import zlib
from collections.abc import Iterator, Mapping
from typing import IO, Any, Final, NamedTuple

from psmc_hil.log.cdr import OPCODE_MESSAGE

try:
    import lz4.frame as _lz4
except ImportError:  # optional
    _lz4 = None
try:
    import zstandard as _zstd
except ImportError:  # optional
    _zstd = None  # type: ignore[assignment]

MCAP_MAGIC: Final = b"\x89MCAP0\r\n"
OP_FOOTER, OP_SCHEMA, OP_CHANNEL = 0x02, 0x03, 0x04
OP_CHUNK, OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_STATISTICS = 0x06, 0x07, 0x08, 0x0B
OP_METADATA, OP_DATA_END = 0x0C, 0x0F
#: Bytes read at each record: its opcode and length, and a chunk's header.
_HEAD_READ: Final = 64
#: Records whose body the reader needs.
_BODIES_READ: Final = frozenset((OP_SCHEMA, OP_CHANNEL, OPCODE_MESSAGE, OP_CHUNK, OP_METADATA))
#: Largest record other than a chunk this reader accepts (schemas, metadata), bytes.
_MAX_OTHER_RECORD: Final = 64 << 20
_KNOWN_OPCODES: Final = frozenset(range(0x01, 0x11))
_U64 = struct.Struct("<Q")
_U32 = struct.Struct("<I")
_CHUNK_HEAD = struct.Struct("<QQQII")  # start, end, uncompressed size, crc, compression len
_READ_BLOCK: Final = 1 << 20

I_CHUNK, I_RECORD, I_BYTES, I_PROBLEM, I_END, I_LOST = range(6)


class IndexedChunk(NamedTuple):
    """One entry of the summary's chunk index: where a chunk is, and its time span (ns)."""

    offset: int
    length: int
    start: int
    end: int


def scan(
    f: IO[bytes],
    size: int,
    index: Mapping[int, IndexedChunk] | None = None,
    data_end: int | None = None,
) -> Iterator[tuple[Any, ...]]:
    """The top-level records of the file from offset 8, in order, as items.

    Chunks come decompressed and CRC-checked; a record whose head is not
    :func:`plausible` makes the scan resume at the next chunk of ``index`` (the summary's
    chunk index, by offset; ``data_end``: where its summary starts) or, without one, search
    forward for the next intact chunk. Items:

    - ``(I_CHUNK, pos, length, start, end, status, payload)``, status ``"ok"`` (payload:
      the records), ``"bad"`` (the reason) or ``"codec"`` (the missing codec);
    - ``(I_RECORD, opcode, body, pos)`` for the other records the walker reads;
    - ``(I_LOST, pos, n, chunks, cut)``: n bytes from pos that hold no readable record;
      chunks: the index's entries inside them (empty without an index); cut: they are the
      record the end of a truncated file cut (else: jumped over after damage);
    - ``(I_PROBLEM, text)``; ``(I_BYTES, n)``: the skipped indexes, once at the end;
    - last ``(I_END, ended)``, ended false when the file stops before DataEnd or Footer.
    """
    starts = sorted(index) if index else []
    pos = 8
    skipped = 0
    while pos + 9 <= size:
        f.seek(pos)
        head = f.read(_HEAD_READ)
        opcode = head[0]
        (length,) = _U64.unpack_from(head, 1)
        end = pos + 9 + length
        if not plausible(head, pos, size):
            # corrupt, or cut by the end of the file: the index, or an intact chunk further on
            if starts:
                k = bisect.bisect_right(starts, pos)
                found = starts[k] if k < len(starts) else None
            else:
                found = resync(f, size, pos + 1)
            stop = found if found is not None else data_end if data_end else size
            inside = [index[o] for o in starts if pos <= o < stop] if index else []
            yield I_LOST, pos, stop - pos, inside, found is None and end > size and not inside
            if found is None:
                if end <= size or inside:
                    yield I_PROBLEM, f"bad record at offset {pos}; nothing readable after"
                break
            yield I_PROBLEM, f"bad record at offset {pos}; resumed at the next chunk at {found}"
            pos = found
            continue
        if opcode in _BODIES_READ:
            f.seek(pos + 9)
            body = f.read(length)
            if len(body) < length:
                yield I_LOST, pos, size - pos, [], True
                break
            if opcode == OP_CHUNK:
                yield (I_CHUNK, pos, length, *open_chunk(body))
            else:
                yield I_RECORD, opcode, body, pos
        else:
            skipped += 9 + length  # indexes: not needed
        if opcode in (OP_DATA_END, OP_FOOTER):
            yield I_BYTES, skipped
            yield I_END, True
            return
        pos = end
    if 8 <= pos < size and pos + 9 > size:
        yield I_LOST, pos, size - pos, [], True
    yield I_BYTES, skipped
    yield I_END, False


def read_summary(f: IO[bytes], size: int) -> tuple[memoryview | None, int, str]:
    """The summary section of a file with an intact footer: (its bytes, its offset, ""),
    or (None, 0, why not: "" when the file has no footer, else the problem)."""
    if size < 8 + 8 + 9 + 20:
        return None, 0, ""
    f.seek(size - 8 - 29)
    tail = f.read(37)
    if tail[-8:] != MCAP_MAGIC or tail[0] != OP_FOOTER:
        return None, 0, ""
    summary_start, _offsets, crc = struct.unpack_from("<QQI", tail, 9)
    if not 8 <= summary_start < size - 37:
        return None, 0, ""
    f.seek(summary_start)
    summary = f.read(size - 37 - summary_start)
    if crc and zlib.crc32(tail[:25], zlib.crc32(summary)) != crc:
        return None, 0, "summary section fails its CRC; read without it"
    return memoryview(summary), summary_start, ""


def chunk_index(summary: memoryview, limit: int) -> dict[int, IndexedChunk]:
    """The ChunkIndex records of a summary section, by chunk offset (entries that do not
    lie between the magic and ``limit``, the summary's offset, are left out).

    :raises struct.error, ValueError: a record of the section does not parse.
    """
    found: dict[int, IndexedChunk] = {}
    pos = 0
    while pos + 9 <= len(summary):
        opcode = summary[pos]
        (length,) = _U64.unpack_from(summary, pos + 1)
        if pos + 9 + length > len(summary):
            raise ValueError("summary record runs past the section")
        if opcode == OP_CHUNK_INDEX:
            start, end, offset, chunk_length = struct.unpack_from("<QQQQ", summary, pos + 9)
            if offset >= 8 and offset + chunk_length <= limit and chunk_length >= 9:
                found[offset] = IndexedChunk(offset, chunk_length, start, end)
        pos += 9 + length
    return found


def open_chunk(body: bytes) -> tuple[int, int, str, Any]:
    """(start, end, status, payload) of one Chunk record body: decompressed, CRC-checked."""
    try:
        start, end, usize, crc, clen = _CHUNK_HEAD.unpack_from(body, 0)
        compression = body[_CHUNK_HEAD.size : _CHUNK_HEAD.size + clen].decode()
        (records_len,) = _U64.unpack_from(body, _CHUNK_HEAD.size + clen)
    except (struct.error, UnicodeDecodeError):
        return 0, 0, "bad", "header damaged"
    offset = _CHUNK_HEAD.size + clen + 8
    compressed = memoryview(body)[offset : offset + records_len]
    if len(compressed) != records_len:
        return start, end, "bad", "records run past the chunk"
    try:
        records = _decompress(compression, compressed, usize)
    except _CodecMissing:
        return start, end, "codec", compression
    except Exception:  # codec errors are codec-specific types
        return start, end, "bad", "does not decompress"
    if len(records) != usize:
        return start, end, "bad", "wrong uncompressed size"
    if crc and zlib.crc32(records) != crc:
        return start, end, "bad", "CRC mismatch"
    return start, end, "ok", records


def resync(f: IO[bytes], size: int, start: int) -> int | None:
    """Offset of the next plausible Chunk record at or after ``start``, or None."""
    pos = start
    while pos < size:
        f.seek(pos)
        block = f.read(_READ_BLOCK + _HEAD_READ)
        if not block:
            return None
        i = block.find(b"\x06")
        while i != -1 and i < _READ_BLOCK:
            if plausible(block[i : i + _HEAD_READ], pos + i, size):
                return pos + i
            i = block.find(b"\x06", i + 1)
        pos += _READ_BLOCK
    return None


def plausible(head: bytes, pos: int, size: int) -> bool:
    """Does the record whose first bytes are ``head`` look intact: a known opcode, inside
    the file, and for a Chunk or MessageIndex, lengths that agree with each other? Checked
    before the body is read, so that a damaged length neither makes the reader skip the
    rest of the file nor allocate it."""
    if len(head) < 9 or head[0] not in _KNOWN_OPCODES:
        return False
    opcode = head[0]
    (length,) = _U64.unpack_from(head, 1)
    if pos + 9 + length > size:
        return False
    if opcode == OP_MESSAGE_INDEX:
        if len(head) < 15:
            return False
        (records_len,) = _U32.unpack_from(head, 11)
        return length == 6 + records_len and records_len % 16 == 0
    if opcode != OP_CHUNK:
        return length <= _MAX_OTHER_RECORD
    if len(head) < 9 + _CHUNK_HEAD.size:
        return False
    clen = _CHUNK_HEAD.unpack_from(head, 9)[-1]
    rest = 9 + _CHUNK_HEAD.size
    if clen > 4 or len(head) < rest + clen + 8:
        return False
    if head[rest : rest + clen] not in (b"", b"lz4", b"zstd"):
        return False
    (records_len,) = _U64.unpack_from(head, rest + clen)
    return _CHUNK_HEAD.size + clen + 8 + records_len == length


class _CodecMissing(Exception):
    """The chunk's codec is not installed."""


def _decompress(compression: str, data: memoryview, size: int) -> bytes:
    if compression == "":
        return data.tobytes()
    if compression == "lz4":
        if _lz4 is None:
            raise _CodecMissing(compression)
        return bytes(_lz4.decompress(data))
    if compression == "zstd":
        if _zstd is None:
            raise _CodecMissing(compression)
        return bytes(_zstd.ZstdDecompressor().decompress(data, max_output_size=size))
    raise ValueError(f"unknown compression {compression!r}")
