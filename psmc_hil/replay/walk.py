"""Reading a gateway log: the records of each chunk, the numpy fast path, the result.

:class:`LogWalker` consumes ``psmc_hil.replay.scan.scan`` (the top-level records, chunks
opened and CRC-checked, resync after damage) and parses each chunk's records: a run of
fixed-size records (``can_msgs/msg/Frame``, ``psmc_hil/msg/CycleState``: see
``psmc_hil.log.cdr``) is sliced with one ``np.frombuffer`` and validated by its constant
bytes (opcode, length, channel, the sequence and string lengths) instead of being
decoded message by message; the gateway writes one chunk per channel, so a whole chunk
is usually one run. A chunk's rows are staged and committed only when the whole chunk
parsed; they are block-copied straight into arrays preallocated from the summary's
message counts when the file has a summary (else grown by doubling), so the peak memory
is about the size of the result. Events (strings) are decoded one by one; they are few.
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Callable, Iterator
from typing import IO, Any, Final, NamedTuple

import numpy as np

from psmc_hil.log import schemas
from psmc_hil.log.cdr import (
    OPCODE_MESSAGE,
    RECORD_PREFIX_SIZE,
    CdrError,
    FixedLayout,
    cycle_state_layout,
    decode_log,
    frame_layout,
    probe_cycle_state,
    probe_frame,
)
from psmc_hil.replay.logdata import (
    FRAME_DTYPE,
    Event,
    LogData,
    LogReadError,
    Progress,
    ReadReport,
    state_dtype,
)
from psmc_hil.replay.scan import (
    I_BYTES,
    I_CHUNK,
    I_LOST,
    I_PROBLEM,
    I_RECORD,
    MCAP_MAGIC,
    OP_CHANNEL,
    OP_METADATA,
    OP_SCHEMA,
    OP_STATISTICS,
    IndexedChunk,
    chunk_index,
    read_summary,
    scan,
)

_U64 = struct.Struct("<Q")
_U32 = struct.Struct("<I")
_U16 = struct.Struct("<H")
_PARSE_ERRORS: Final = (struct.error, ValueError, IndexError, OverflowError, UnicodeDecodeError)

# channel kinds (0: not the gateway's); and staged items that are not rows
_RX, _TX, _STATE, _EVENTS = 1, 2, 3, 4
_OTHER, _BAD = 0, -1
_KIND_OF_TOPIC: Final = {
    (schemas.TOPIC_CAN_RX, schemas.FRAME_SCHEMA): _RX,
    (schemas.TOPIC_CAN_TX, schemas.FRAME_SCHEMA): _TX,
    (schemas.TOPIC_STATE, schemas.CYCLE_STATE_SCHEMA): _STATE,
    (schemas.TOPIC_EVENTS, schemas.LOG_SCHEMA): _EVENTS,
}

#: Offset of the log time in a Message record.
_LOG_TIME: Final = 15
#: Index of ``id`` in a frame layout's fields, and the bytes from ``id`` to the end of
#: ``data`` (u32, 3 bools, u8, 8 bytes: contiguous in CDR and in FRAME_DTYPE).
_FRAME_ID_FIELD: Final = 2
_FRAME_BODY: Final = 16
#: Index of ``cycle`` in a CycleState layout's fields (after the header's stamp).
_STATE_CYCLE_FIELD: Final = 2


class _Channel(NamedTuple):
    topic: str
    kind: int  # 0 unknown


class _Rows:
    """A growing array of rows: preallocated when the count is known, else doubled."""

    def __init__(self, dtype: np.dtype[Any], expected: int) -> None:
        self.dtype = dtype
        self._buf = np.empty(max(expected, 0), dtype=dtype)
        self._exact = expected > 0
        self.count = 0

    def reserve(self, k: int) -> np.ndarray[Any, Any]:
        """A view of the next k rows, to fill."""
        need = self.count + k
        if need > len(self._buf):
            grown = np.empty(max(need, 2 * len(self._buf), 1024), dtype=self.dtype)
            grown[: self.count] = self._buf[: self.count]
            self._buf = grown
            self._exact = False
        view = self._buf[self.count : need]
        self.count = need
        return view

    def result(self) -> np.ndarray[Any, Any]:
        """The rows; trimmed (a copy) when the preallocation was not exact."""
        if self.count == len(self._buf):
            return self._buf
        out = self._buf[: self.count].copy()
        self._buf = np.empty(0, dtype=self.dtype)
        return out


class _Sinks:
    """Where decoded rows go, per kind."""

    def __init__(self) -> None:
        self.rx: _Rows | None = None
        self.tx: _Rows | None = None
        self.states: _Rows | None = None
        self.state_shape: tuple[int, int] | None = None
        self.events: list[Event] = []


class LogWalker:
    """One pass over an open log file (module docstring); :meth:`run` once.

    :param f: the file, binary. :param size: its size, bytes. :param name: its path.
    :param strict: raise :class:`LogReadError` on an unknown schema.
    :param progress: called now and then with (bytes done, bytes total).
    """

    def __init__(
        self, f: IO[bytes], size: int, name: str, strict: bool, progress: Progress | None
    ) -> None:
        self._f = f
        self._size = size
        self._name = name
        self._strict = strict
        self._progress = progress
        self.report = ReadReport(bytes_total=size)
        self._schemas: dict[int, tuple[str, str, bytes]] = {}
        self._channels: dict[int, _Channel] = {}
        self._kind_lut = np.zeros(1 << 16, dtype=np.uint8)
        self._frame_layouts: dict[int, tuple[FixedLayout, np.dtype[Any]]] = {}
        self._state_layouts: dict[tuple[int, int, int], tuple[FixedLayout, np.dtype[Any]]] = {}
        self._sinks = _Sinks()
        self._templates: dict[tuple[int, int | None], tuple[Any, Any]] = {}
        self._last_layout: dict[int, tuple[FixedLayout, np.dtype[Any]]] = {}
        self._metadata: dict[str, dict[str, str]] = {}
        self._counts: dict[int, int] = {}
        self._times: list[int] = []  # message time bounds seen (chunk headers, statistics)
        self._stat_counts: dict[int, int] | None = None
        self._index: dict[int, IndexedChunk] = {}
        self._data_end: int | None = None
        self._lost_ns: list[tuple[int, int]] = []  # log-time spans of lost chunks

    # ------------------------------------------------------------------ top level

    def run(self) -> LogData:
        """Read the whole file.

        :raises LogReadError: not MCAP, an unknown schema (strict), or a read error.
        """
        head = self._f.read(8)
        if head != MCAP_MAGIC:
            raise LogReadError(f"{self._name}: not an MCAP file (bad magic)")
        self._read_summary()
        items = scan(self._f, self._size, self._index, self._data_end)
        self.report.truncated = not self._consume(items)
        if self._progress is not None:
            self._progress(self._size, self._size)
        return self._finish()

    def _consume(self, items: Iterator[tuple[Any, ...]]) -> bool:
        """Handle the scanner's items in file order; True when the file ended properly."""
        chunks_since_progress = 0
        for item in items:
            kind = item[0]
            if kind == I_CHUNK:
                self._chunk(*item[1:])
                chunks_since_progress += 1
                if self._progress is not None and chunks_since_progress >= 64:
                    chunks_since_progress = 0
                    self._progress(item[1] + 9 + item[2], self._size)
            elif kind == I_RECORD:
                self._top_record(*item[1:])
            elif kind == I_BYTES:
                self.report.bytes_read += item[1]
            elif kind == I_LOST:
                self._lost(*item[1:])
            elif kind == I_PROBLEM:
                self.report.problem(item[1])
            else:
                return bool(item[1])
        return False

    def _read_summary(self) -> None:
        """Statistics, channels and the chunk index from the summary section, when the file
        has an intact one."""
        summary, start, problem = read_summary(self._f, self._size)
        if problem:
            self.report.problem(problem)
        if summary is None:
            return
        try:
            self._parse_summary(summary)
            self._index = chunk_index(summary, start)
        except LogReadError:
            raise
        except _PARSE_ERRORS:
            self.report.problem("summary section damaged; read without it")
            return
        self._data_end = start
        self.report.summary_present = True

    def _lost(self, pos: int, length: int, chunks: list[IndexedChunk], cut: bool) -> None:
        """Bytes that hold no readable record (scan's ``I_LOST``), with the chunks the index
        places in them; ``cut``: the end of a truncated file. With a chunk index, bytes that
        hold none of its chunks held only indexes: nothing of the log is lost there."""
        if self._index and not chunks and not cut:
            return
        self.report.bytes_lost += length
        if cut:
            self.report.bytes_cut += length
            return
        self.report.chunks_bad += len(chunks)
        for chunk in chunks:
            self._lost_ns.append((chunk.start, chunk.end))
        if not chunks:
            self.report.lost_unplaced += length

    def _parse_summary(self, data: memoryview) -> None:
        pos = 0
        while pos + 9 <= len(data):
            opcode = data[pos]
            (length,) = _U64.unpack_from(data, pos + 1)
            body = data[pos + 9 : pos + 9 + length]
            if len(body) < length:
                raise ValueError("summary record runs past the section")
            if opcode == OP_STATISTICS:
                start, end = struct.unpack_from("<QQ", body, 26)
                self._times.extend((start, end))
                (counts_len,) = _U32.unpack_from(body, 42)
                counts = {}
                for i in range(counts_len // 10):
                    channel_id, count = struct.unpack_from("<HQ", body, 46 + 10 * i)
                    counts[channel_id] = count
                self._stat_counts = counts
            elif opcode in (OP_SCHEMA, OP_CHANNEL):
                self._top_record(opcode, bytes(body), -1)
            pos += 9 + length

    def _top_record(self, opcode: int, body: bytes, pos: int) -> None:
        try:
            if opcode == OP_SCHEMA:
                self._schema(body)
            elif opcode == OP_CHANNEL:
                self._channel(body)
            elif opcode == OP_METADATA:
                name, used = mcap_string(body, 0)
                self._metadata[name] = mcap_string_map(body, used)
            elif opcode == OPCODE_MESSAGE:
                self._records(bytes(body), prefixed=False)
        except LogReadError:
            raise
        except (*_PARSE_ERRORS, _BadChunk):
            self.report.problem(f"damaged record (opcode {opcode:#04x}) at offset {pos}, skipped")
            return
        self.report.bytes_read += 9 + len(body)

    def _schema(self, body: bytes) -> None:
        (schema_id,) = _U16.unpack_from(body, 0)
        name, pos = mcap_string(body, 2)
        encoding, pos = mcap_string(body, pos)
        (length,) = _U32.unpack_from(body, pos)
        data = body[pos + 4 : pos + 4 + length]
        if len(data) != length:
            raise ValueError("schema data runs past its record")
        self._schemas.setdefault(schema_id, (name, encoding, bytes(data)))

    def _channel(self, body: bytes) -> None:
        channel_id, schema_id = struct.unpack_from("<HH", body, 0)
        topic, pos = mcap_string(body, 4)
        encoding, pos = mcap_string(body, pos)
        if channel_id in self._channels:
            return
        schema = self._schemas.get(schema_id)
        kind = 0
        schema_name = schema[0] if schema else "(no schema)"
        if schema and encoding == schemas.MESSAGE_ENCODING:
            kind = _KIND_OF_TOPIC.get((topic, schema[0]), 0)
            if kind == _STATE and schema[2].decode("utf-8", "replace") != schemas.CYCLE_STATE_TEXT:
                kind = 0
                schema_name += " (another version)"
        if kind == 0:
            self.report.unknown[topic] = schema_name
            if self._strict:
                raise LogReadError(
                    f"{self._name}: channel {topic} has unknown schema {schema_name}"
                )
        self._channels[channel_id] = _Channel(topic, kind)
        self._kind_lut[channel_id] = kind

    # ------------------------------------------------------------------ chunks

    def _chunk(
        self, pos: int, length: int, start: int, end: int, status: str, payload: Any
    ) -> None:
        """One chunk as the scanner opened it: parse its records, or count it as bad."""
        if status == "codec":
            self.report.chunks_skipped += 1
            self.report.problem(f"chunk at offset {pos}: {payload} not installed")
            return
        if status == "bad":
            self._bad_chunk(pos, length, payload, start, end)
            return
        try:
            self._records(payload, prefixed=True)
        except LogReadError:
            raise
        except (_BadChunk, *_PARSE_ERRORS) as exc:
            self._bad_chunk(pos, length, str(exc), start, end)
            return
        self.report.chunks_ok += 1
        self.report.bytes_read += 9 + length
        self._times.extend((start, end))

    def _bad_chunk(self, pos: int, length: int, why: str, start: int, end: int) -> None:
        self.report.chunks_bad += 1
        self.report.bytes_lost += 9 + length
        indexed = self._index.get(pos)
        if indexed is not None:  # the summary's times, not the damaged header's
            start, end = indexed.start, indexed.end
        self.report.problem(f"chunk at offset {pos} ({9 + length} bytes) skipped: {why}")
        if 0 < start <= end and end - start < 3600 * 10**9:
            self._times.extend((start, end))
            self._lost_ns.append((start, end))
        else:
            self.report.lost_unplaced += 9 + length

    def _records(self, buf: bytes, *, prefixed: bool) -> None:
        """Walk the records of one chunk; whole runs of fixed-size records at once.

        All of the chunk's rows are staged and committed only if the chunk parses to its
        end, so a damaged chunk contributes nothing.

        :raises _BadChunk: a record runs past the chunk or does not parse.
        """
        if not prefixed:  # a top-level Message record: re-add its opcode and length
            buf = bytes([OPCODE_MESSAGE]) + _U64.pack(len(buf)) + buf
        staged: list[tuple[int, Any]] = []
        pos, end = 0, len(buf)
        window = 0  # 0: try the whole remaining chunk first
        while pos < end:
            if pos + 9 > end:
                raise _BadChunk("record header cut")
            opcode = buf[pos]
            (length,) = _U64.unpack_from(buf, pos + 1)
            rec_end = pos + 9 + length
            if rec_end > end:
                raise _BadChunk(f"record at {pos} runs past the chunk")
            if opcode == OPCODE_MESSAGE:
                if length < RECORD_PREFIX_SIZE - 9:
                    raise _BadChunk(f"message record at {pos} too short")
                (channel_id,) = _U16.unpack_from(buf, pos + 9)
                kind = int(self._kind_lut[channel_id])
                if kind in (_RX, _TX, _STATE):
                    taken, window = self._run(buf, pos, kind, length, window, staged)
                    if taken:
                        pos += taken
                        continue
                    staged.append((_BAD, None))
                elif kind == _EVENTS:
                    self._event(buf, pos, rec_end, staged)
                else:
                    staged.append((_OTHER, channel_id))
            elif opcode in (OP_SCHEMA, OP_CHANNEL):
                try:
                    (self._schema if opcode == OP_SCHEMA else self._channel)(buf[pos + 9 : rec_end])
                except LogReadError:
                    raise
                except _PARSE_ERRORS as exc:
                    raise _BadChunk(f"damaged schema/channel record at {pos}") from exc
            pos = rec_end
        self._commit(staged)

    def _event(self, buf: bytes, pos: int, rec_end: int, staged: list[tuple[int, Any]]) -> None:
        (channel_id,) = _U16.unpack_from(buf, pos + 9)
        (log_time,) = _U64.unpack_from(buf, pos + 15)
        try:
            entry = decode_log(buf[pos + RECORD_PREFIX_SIZE : rec_end])
        except CdrError:
            staged.append((_BAD, None))
            return
        staged.append((_EVENTS, (channel_id, Event(log_time, entry.level, entry.name, entry.msg))))

    def _layout(self, kind: int, payload: bytes) -> tuple[FixedLayout, np.dtype[Any]] | None:
        """The fixed layout of one message payload (cached by its variable sizes)."""
        try:
            if kind == _STATE:
                frame_id, n, m = probe_cycle_state(payload)
                key = (len(frame_id.encode()), n, m)
                if key not in self._state_layouts:
                    layout = cycle_state_layout(n, m, frame_id)
                    self._state_layouts[key] = (layout, layout.record_dtype())
                return self._state_layouts[key]
            frame_id = probe_frame(payload)
            flen = len(frame_id.encode())
            if flen not in self._frame_layouts:
                layout = frame_layout(frame_id)
                self._frame_layouts[flen] = (layout, layout.record_dtype())
            return self._frame_layouts[flen]
        except CdrError:
            return None

    def _run(
        self,
        buf: bytes,
        pos: int,
        kind: int,
        length: int,
        window: int,
        staged: list[tuple[int, Any]],
    ) -> tuple[int, int]:
        """Take the run of same-layout records of one kind starting at ``pos``.

        A run of frames may mix ``/can/rx`` and ``/can/tx`` (files of other writers).

        :return: (bytes taken, next window); 0 bytes when the first record does not fit.
        """
        (channel_id,) = _U16.unpack_from(buf, pos + 9)
        found = self._last_layout.get(channel_id)
        if found is None or found[0].record_size != 9 + length:
            # probe the variable sizes; the constants check below validates every record
            found = self._layout(kind, buf[pos + RECORD_PREFIX_SIZE : pos + 9 + length])
            if found is None or found[0].record_size != 9 + length:
                return 0, window
            self._last_layout[channel_id] = found
        layout, dtype = found
        size = layout.record_size
        available = (len(buf) - pos) // size
        count = available if window == 0 else min(window, available)
        matrix = np.frombuffer(buf, dtype=np.uint8, count=count * size, offset=pos)
        matrix = matrix.reshape(count, size)
        good = _leading(self._check(matrix, layout, channel_id))
        mixed = False
        if good < count and kind != _STATE:
            # maybe /can/rx and /can/tx interleaved in one chunk (another writer's file)
            ok = self._check(matrix, layout, None)
            channels = matrix[:, 9].astype(np.uint16) | (matrix[:, 10].astype(np.uint16) << 8)
            codes = self._kind_lut[channels]
            ok &= (codes == _RX) | (codes == _TX)
            good_mixed = _leading(ok)
            if good_mixed > good:
                good, mixed = good_mixed, True
        if good == 0:
            return 0, window
        rows = np.frombuffer(buf, dtype=dtype, count=good, offset=pos)
        staged.append((kind, (channel_id, layout, rows, mixed)))
        next_window = (window * 2 if window else 0) if good == count else 64
        return good * size, min(next_window, 1 << 16)

    def _check(
        self, matrix: np.ndarray[Any, Any], layout: FixedLayout, channel_id: int | None
    ) -> np.ndarray[Any, Any]:
        """Per record: do its constant bytes (opcode, length, channel unless None, the
        layout's constants) hold the layout's values?"""
        key = (id(layout), channel_id)
        template = self._templates.get(key)
        if template is None:
            template = self._templates[key] = _template(layout, channel_id)
        columns, expected = template
        return np.asarray((matrix[:, columns] == expected).all(axis=1))

    def _commit(self, staged: list[tuple[int, Any]]) -> None:
        sinks = self._sinks
        for kind, item in staged:
            if kind == _BAD:
                self.report.bad_messages += 1
                continue
            if kind == _OTHER:
                self._count(item, 1)
                continue
            if kind == _EVENTS:
                channel_id, event = item
                sinks.events.append(event)
                self._count(channel_id, 1)
                continue
            channel_id, layout, rows, mixed = item
            if kind == _STATE:
                if self._commit_states(layout, rows):
                    self._count(channel_id, len(rows))
            elif not mixed:
                self._commit_frames(kind, channel_id, layout, rows)
            else:
                channels = rows["channel"]
                for one in np.unique(channels):
                    code = int(self._kind_lut[one])
                    self._commit_frames(code, int(one), layout, rows[channels == one])

    def _commit_frames(
        self, kind: int, channel_id: int, layout: FixedLayout, rows: np.ndarray[Any, Any]
    ) -> None:
        sinks = self._sinks
        if kind == _RX:
            if sinks.rx is None:
                sinks.rx = _Rows(FRAME_DTYPE, self._expected(_RX, FRAME_DTYPE.itemsize))
            dst = sinks.rx.reserve(len(rows))
        else:
            if sinks.tx is None:
                sinks.tx = _Rows(FRAME_DTYPE, self._expected(_TX, FRAME_DTYPE.itemsize))
            dst = sinks.tx.reserve(len(rows))
        # FRAME_DTYPE is the log time followed by the record's id..data bytes, verbatim
        start = RECORD_PREFIX_SIZE + layout.fields[_FRAME_ID_FIELD].offset
        blocks = ((_LOG_TIME, 0, 8), (start, 8, _FRAME_BODY))
        _block_copier(layout.record_size, FRAME_DTYPE.itemsize, blocks)(rows, dst)
        self._count(channel_id, len(rows))

    def _expected(self, kind: int, itemsize: int) -> int:
        """Rows of this kind to preallocate: the summary's count, 0 when unknown or when it
        is more than the file could hold (a damaged summary must not allocate terabytes)."""
        if self._stat_counts is None:
            return 0
        count = sum(
            count
            for channel_id, count in self._stat_counts.items()
            if channel_id in self._channels and self._channels[channel_id].kind == kind
        )
        return count if count * itemsize <= 16 * self._size else 0

    def _commit_states(self, layout: FixedLayout, rows: np.ndarray[Any, Any]) -> bool:
        shape = (int(rows.dtype["p"].shape[0]), int(rows.dtype["q"].shape[0]))
        sinks = self._sinks
        if sinks.states is None:
            sinks.state_shape = shape
            dtype = state_dtype(*shape)
            sinks.states = _Rows(dtype, self._expected(_STATE, dtype.itemsize))
        elif shape != sinks.state_shape:
            self.report.bad_messages += len(rows)
            self.report.problem(
                f"{len(rows)} states with n, m = {shape} unlike the first {sinks.state_shape}"
            )
            return False
        # state_dtype mirrors the message from ``cycle`` on: one block copy per row
        start = RECORD_PREFIX_SIZE + layout.fields[_STATE_CYCLE_FIELD].offset
        size = layout.record_size - start
        itemsize = sinks.states.dtype.itemsize
        if size != itemsize - 8:  # cannot happen for a layout of this (n, m)
            raise _BadChunk(f"CycleState layout of {size} bytes does not fit its rows")
        dst = sinks.states.reserve(len(rows))
        copy = _block_copier(layout.record_size, itemsize, ((start, 0, size),))
        copy(rows, dst)
        dst["stamp_ns"] = rows["log_time"]
        return True

    def _count(self, channel_id: int, k: int) -> None:
        self._counts[channel_id] = self._counts.get(channel_id, 0) + k

    # ------------------------------------------------------------------ result

    def _finish(self) -> LogData:
        sinks, report = self._sinks, self.report
        n, m = sinks.state_shape or (0, 0)
        states = sinks.states.result() if sinks.states else np.empty(0, state_dtype(n, m))
        frames_rx = sinks.rx.result() if sinks.rx else np.empty(0, FRAME_DTYPE)
        frames_tx = sinks.tx.result() if sinks.tx else np.empty(0, FRAME_DTYPE)
        sinks.states = sinks.rx = sinks.tx = None
        for channel_id, count in sorted(self._counts.items()):
            topic = (
                self._channels[channel_id].topic
                if channel_id in self._channels
                else (f"channel {channel_id}")
            )
            report.messages[topic] = report.messages.get(topic, 0) + count
        if self._stat_counts is not None:
            for channel_id, count in sorted(self._stat_counts.items()):
                channel = self._channels.get(channel_id)
                if channel is not None:
                    report.expected_messages[channel.topic] = count
        self._durations(states, frames_rx, frames_tx)
        self._lost_spans(states)
        return LogData(
            states=states,
            frames_rx=frames_rx,
            frames_tx=frames_tx,
            events=sinks.events,
            metadata=self._metadata,
            report=report,
            path=self._name,
        )

    def _durations(
        self,
        states: np.ndarray[Any, Any],
        frames_rx: np.ndarray[Any, Any],
        frames_tx: np.ndarray[Any, Any],
    ) -> None:
        report = self.report
        stamps = states["stamp_ns"]
        period = 0.0
        if len(stamps) >= 2:
            period = float(np.median(np.diff(stamps[: min(len(stamps), 10000)]))) / 1e9
            period = max(period, 0.0)
            expected = report.expected_messages.get(schemas.TOPIC_STATE)
            report.recovered_s = len(stamps) * period
            if expected:
                report.total_s = expected * period
                return
        elif len(frames_rx) + len(frames_tx):
            times = np.concatenate([frames_rx["t_ns"], frames_tx["t_ns"]])
            report.recovered_s = float(times.max() - times.min()) / 1e9
        if self._times:
            report.total_s = (max(self._times) - min(self._times)) / 1e9 + period
        if report.truncated:
            # the end is unknown; the run's planned duration is the best guess there is
            report.total_s = _planned_duration(self._metadata)
            report.total_is_planned = report.total_s > 0


    def _lost_spans(self, states: np.ndarray[Any, Any]) -> None:
        """The lost chunks' log-time spans in experiment time (or, without states, in s
        from the first log time), merged where they overlap."""
        if not self._lost_ns:
            return
        if len(states):
            t0, base = float(states["t"][0]), int(states["stamp_ns"][0])
        else:
            t0, base = 0.0, min(self._times) if self._times else 0
        spans: list[tuple[float, float]] = []
        for start, end in sorted(self._lost_ns):
            a, b = t0 + (start - base) / 1e9, t0 + (end - base) / 1e9
            if spans and a <= spans[-1][1]:
                spans[-1] = (spans[-1][0], max(spans[-1][1], b))
            else:
                spans.append((a, b))
        self.report.lost_spans = spans


class _BadChunk(Exception):
    """A chunk's records do not parse."""


@functools.lru_cache(maxsize=64)
def _block_copier(
    src_size: int, dst_size: int, blocks: tuple[tuple[int, int, int], ...]
) -> Callable[[np.ndarray[Any, Any], np.ndarray[Any, Any]], None]:
    """A copy of byte blocks (source offset, destination offset, bytes) from each row of a
    record array to each row of a result array: each block is one numpy void field, so a
    block is copied row by row with one memcpy-like inner loop."""
    names = [f"b{i}" for i in range(len(blocks))]
    formats = [f"V{size}" for _src, _dst, size in blocks]
    src_view = np.dtype(
        {
            "names": names,
            "formats": formats,
            "offsets": [b[0] for b in blocks],
            "itemsize": src_size,
        }
    )
    dst_view = np.dtype(
        {
            "names": names,
            "formats": formats,
            "offsets": [b[1] for b in blocks],
            "itemsize": dst_size,
        }
    )

    def copy(src: np.ndarray[Any, Any], dst: np.ndarray[Any, Any]) -> None:
        s, d = src.view(src_view), dst.view(dst_view)
        for name in names:
            d[name] = s[name]

    return copy


def _planned_duration(metadata: dict[str, dict[str, str]]) -> float:
    """``duration`` of the ``psmc_hil.run`` metadata, s (0 when absent or not a number)."""
    try:
        value = float(metadata.get(schemas.METADATA_RUN, {}).get("duration", "0"))
    except ValueError:
        return 0.0
    return value if 0.0 < value < float("inf") else 0.0


def _leading(ok: np.ndarray[Any, Any]) -> int:
    """Number of leading True values."""
    return len(ok) if bool(ok.all()) else int(np.argmin(ok))


def _template(layout: FixedLayout, channel_id: int | None) -> tuple[Any, Any]:
    """(byte columns, expected bytes) of the constant part of a layout's records."""
    head = bytes([OPCODE_MESSAGE]) + _U64.pack(layout.record_size - 9)
    columns = list(range(9))
    values = list(head)
    if channel_id is not None:
        columns += [9, 10]
        values += list(_U16.pack(channel_id))
    for offset, _dtype, value in layout.constants:
        start = RECORD_PREFIX_SIZE + offset
        columns += range(start, start + 4)
        values += list(_U32.pack(value))
    return np.array(columns, dtype=np.intp), np.array(values, dtype=np.uint8)


def mcap_string(data: bytes | memoryview, pos: int) -> tuple[str, int]:
    (length,) = _U32.unpack_from(data, pos)
    raw = data[pos + 4 : pos + 4 + length]
    if len(raw) != length:
        raise ValueError("string runs past its record")
    return bytes(raw).decode("utf-8"), pos + 4 + length


def mcap_string_map(data: bytes | memoryview, pos: int) -> dict[str, str]:
    (length,) = _U32.unpack_from(data, pos)
    pos += 4
    end = pos + length
    if end > len(data):
        raise ValueError("map runs past its record")
    out: dict[str, str] = {}
    while pos < end:
        key, pos = mcap_string(data, pos)
        value, pos = mcap_string(data, pos)
        out[key] = value
    return out
