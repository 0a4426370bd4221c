"""psmc_hil.replay.reader: read_log decodes every field the logger wrote, salvages truncated and
corrupt files, and fails only with a one-line LogReadError."""

from __future__ import annotations

import io
from pathlib import Path

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.stream_reader import breakup_chunk
from mcap.writer import CompressionType, Writer

from psmc_hil.log import schemas
from psmc_hil.log.cdr import CycleStateEncoder, FrameEncoder
from psmc_hil.log.records import CycleRecord
from psmc_hil.log.schemas import CYCLE_STATE_FIELDS, LogLevel
from psmc_hil.log.writer import CHANNEL_RX, CHANNEL_STATE, CHANNEL_TX, McapLogger
from psmc_hil.replay.reader import FRAME_DTYPE, LogReadError, read_log, state_dtype

CYCLES = 1200


def _state(k: int, n: int = 2, m: int = 2) -> CycleRecord:
    rec = CycleRecord(n, m)
    rec.cycle, rec.t = k, k * 1e-3 - 0.5
    for i, (name, typ, kind, _unit) in enumerate(CYCLE_STATE_FIELDS):
        if name in ("cycle", "t"):
            continue
        size = {"1": 1, "n": n, "m": m}[kind]
        if typ == "float64":
            values: list[float] | list[int] = [k * 0.001 + i + 0.1 * j for j in range(size)]
        elif typ == "uint16":
            values = [(k * 7 + i + j) % 65536 for j in range(size)]
        elif typ == "uint32":
            values = [k % 128]
        else:
            values = [(-1) ** j * (k + i * 1000 + j) for j in range(size)]
        setattr(rec, name, values[0] if kind == "1" else values)
    return rec


def _frame(k: int) -> can.Message:
    return can.Message(
        arbitration_id=0x180 + k % 5 if k % 7 else 0x1ABCDE,
        is_extended_id=not k % 7,
        is_remote_frame=k % 11 == 0,
        data=bytes((k + j) % 256 for j in range(k % 9)),
    )


def _write(path: Path, cycles: int = CYCLES, **kwargs: object) -> None:
    meta = {
        "psmc_hil.run": {"version": "0.1.0", "duration": repr(cycles / 1000)},
        "psmc_hil.drives": {"node1.sign": "-1"},
    }
    with McapLogger(str(path), n=2, m=2, channel_name="vcan0", metadata=meta, **kwargs) as log:  # type: ignore[arg-type]
        log.event(LogLevel.INFO, "loop", "bring-up done", 0)
        for k in range(cycles):
            t = 1_000_000_000 + k * 1_000_000
            log.frame("tx", _frame(k), t)
            log.frame("rx", _frame(k + 1), t + 300_000)
            log.frame("rx", _frame(k + 2), t + 400_000)
            log.state(_state(k), t)
            if k == cycles // 2:
                log.event(LogLevel.WARN, "watchdog.feedback", "TPDO late", t)
        log.add_metadata("psmc_hil.config", {"yaml": "scenario:\n  seed: 0\n"})


@pytest.fixture(scope="module")
def log_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("log") / "run.mcap"
    _write(path)
    return path


def test_every_field_round_trips(log_file: Path) -> None:
    data = read_log(log_file)
    assert data.report.complete and data.report.summary_present
    assert data.report.describe() == "read 1.2 s of 1.2 s (100 %)"
    assert data.states.dtype == state_dtype(2, 2) and (data.n, data.m) == (2, 2)
    assert len(data.states) == CYCLES
    for k in (0, 1, 599, CYCLES - 1):
        row, want = data.states[k], _state(k)
        assert row["stamp_ns"] == 1_000_000_000 + k * 1_000_000
        for name, _typ, kind, _unit in CYCLE_STATE_FIELDS:
            got = row[name].tolist()
            assert got == (getattr(want, name) if kind == "1" else list(getattr(want, name)))
    assert data.frames_rx.dtype == FRAME_DTYPE
    assert (len(data.frames_tx), len(data.frames_rx)) == (CYCLES, 2 * CYCLES)
    for k in (0, 5, 7, 11, CYCLES - 1):
        for row, msg, t in (
            (data.frames_tx[k], _frame(k), k * 1_000_000),
            (data.frames_rx[2 * k + 1], _frame(k + 2), k * 1_000_000 + 400_000),
        ):
            assert row["t_ns"] == 1_000_000_000 + t
            assert row["id"] == msg.arbitration_id and row["dlc"] == msg.dlc
            assert (bool(row["is_extended"]), bool(row["is_rtr"])) == (
                msg.is_extended_id,
                msg.is_remote_frame,
            )
            assert not row["is_error"]
            assert bytes(row["data"]) == bytes(msg.data).ljust(8, b"\0")
    assert [(e.level, e.name, e.msg) for e in data.events] == [
        (LogLevel.INFO, "loop", "bring-up done"),
        (LogLevel.WARN, "watchdog.feedback", "TPDO late"),
    ]
    assert data.metadata["psmc_hil.drives"] == {"node1.sign": "-1"}
    assert data.metadata["psmc_hil.config"]["yaml"].startswith("scenario:")
    assert data.report.messages == data.report.expected_messages


def test_progress_reaches_the_end(log_file: Path) -> None:
    calls: list[tuple[int, int]] = []
    read_log(log_file, progress=lambda done, total: calls.append((done, total)))
    size = log_file.stat().st_size
    assert calls[-1] == (size, size)
    assert [c[0] for c in calls] == sorted(c[0] for c in calls)


def _chunks(path: Path) -> list[tuple[int, int, dict[int, int]]]:
    """(start, end offset, messages per channel) of every chunk."""
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    out = []
    raw = path.read_bytes()
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    for index in summary.chunk_indexes:
        start = index.chunk_start_offset
        end = start + index.chunk_length
        stream = io.BytesIO(raw[start:end])
        chunk = next(
            r
            for r in StreamReader(stream, skip_magic=True, emit_chunks=True).records
            if isinstance(r, Chunk)
        )
        counts: dict[int, int] = {}
        for record in breakup_chunk(chunk):
            channel_id = getattr(record, "channel_id", None)
            if channel_id is not None:
                counts[channel_id] = counts.get(channel_id, 0) + 1
        out.append((start, end, counts))
    return out


def test_truncated_file_gives_every_complete_chunk(log_file: Path, tmp_path: Path) -> None:
    raw = log_file.read_bytes()
    chunks = _chunks(log_file)
    full = read_log(log_file)
    rng = np.random.default_rng(7)
    cuts = sorted(
        {
            *(end for _s, end, _c in chunks[::3]),
            *(s + 17 for s, _e, _c in chunks[::4]),
            *rng.integers(8, len(raw), 25).tolist(),
            8,
            9,
            100,
        }
    )
    for cut in cuts:
        path = tmp_path / "cut.mcap"
        path.write_bytes(raw[:cut])
        data = read_log(path)
        complete = [c for _s, end, c in chunks if end <= cut]
        want_states = sum(c.get(CHANNEL_STATE, 0) for c in complete)
        want_rx = sum(c.get(CHANNEL_RX, 0) for c in complete)
        assert len(data.states) == want_states, cut
        assert len(data.frames_rx) == want_rx, cut
        if want_states:
            assert np.array_equal(data.states, full.states[:want_states])
        assert data.report.truncated and data.report.chunks_bad == 0
        if want_states:
            share = 100 * want_states // CYCLES  # floored: 99.6 % is not "100 %"
            assert data.report.describe().startswith(
                f"recovered {want_states / 1000:.1f} s of 1.2 s planned of states ({share} %)"
            )


def _corrupt(raw: bytes, offset: int) -> bytes:
    out = bytearray(raw)
    out[offset] ^= 0x5A
    return bytes(out)


def test_corrupt_chunk_is_skipped_and_reported(log_file: Path, tmp_path: Path) -> None:
    raw = log_file.read_bytes()
    chunks = _chunks(log_file)
    state_chunks = [(s, e, c) for s, e, c in chunks if CHANNEL_STATE in c]
    start, end, counts = state_chunks[1]
    path = tmp_path / "bad.mcap"
    path.write_bytes(_corrupt(raw, (start + end) // 2))  # inside the compressed records
    data = read_log(path)
    report = data.report
    assert report.chunks_bad == 1 and report.chunks_ok == len(chunks) - 1
    assert len(data.states) == CYCLES - counts[CHANNEL_STATE]
    assert len(data.frames_rx) == 2 * CYCLES and not report.truncated
    assert "LOST 1 chunk, " in report.describe()
    assert f"missing {counts[CHANNEL_STATE]} of {CYCLES} /psmc/state" in report.describe()
    assert report.describe().startswith("recovered")
    assert any("skipped" in p for p in report.problems)


@pytest.mark.parametrize("grow", [2**62, 30_000, -1])
def test_corrupt_record_length_resyncs_to_the_next_chunk(
    log_file: Path, tmp_path: Path, grow: int
) -> None:
    raw = bytearray(log_file.read_bytes())
    chunks = _chunks(log_file)
    start, end, counts = chunks[2]
    length = end - start - 9
    # beyond the file, inside it (would swallow the next chunks), or one byte short
    new_length = grow if grow > 2**32 else length + grow
    raw[start + 1 : start + 9] = new_length.to_bytes(8, "little")
    path = tmp_path / "len.mcap"
    path.write_bytes(bytes(raw))
    data = read_log(path)
    lost = sum(counts.values())
    total = sum(len(x) for x in (data.states, data.frames_rx, data.frames_tx))
    assert total == 4 * CYCLES - lost
    assert any("resumed at the next chunk" in p for p in data.report.problems)


def test_crc_mismatch_in_uncompressed_chunk(tmp_path: Path) -> None:
    path = tmp_path / "plain.mcap"
    _write(path, 300, compression="none")
    raw = path.read_bytes()
    chunks = _chunks(path)
    _start, end, counts = next(c for c in chunks if CHANNEL_TX in c[2])
    path.write_bytes(_corrupt(raw, end - 5))  # a payload byte: only the CRC can tell
    data = read_log(path)
    assert data.report.chunks_bad == 1
    assert len(data.frames_tx) == 300 - counts[CHANNEL_TX]
    assert any("CRC mismatch" in p for p in data.report.problems)


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        (b"", "not an MCAP file"),
        (b"hello world, not mcap", "not an MCAP file"),
        (b"\x89MCAP0\r", "not an MCAP file"),
    ],
)
def test_not_mcap_is_one_line_error(tmp_path: Path, content: bytes, needle: str) -> None:
    path = tmp_path / "x.mcap"
    path.write_bytes(content)
    with pytest.raises(LogReadError, match=needle) as info:
        read_log(path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)


def test_missing_file_and_directory_are_one_line_errors(tmp_path: Path) -> None:
    with pytest.raises(LogReadError, match="cannot open"):
        read_log(tmp_path / "nope.mcap")
    with pytest.raises(LogReadError):
        read_log(tmp_path)


def _foreign(path: Path, *, extra_topic: bool) -> None:
    """A file written by mcap's own Writer: rx and tx interleaved in one chunk."""
    frames = FrameEncoder("can0")
    states = CycleStateEncoder(2, 3, "can0")
    with path.open("wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD, chunk_size=4096)
        w.start("ros2", "test")
        fs = w.register_schema(schemas.FRAME_SCHEMA, "ros2msg", schemas.FRAME_TEXT.encode())
        ss = w.register_schema(
            schemas.CYCLE_STATE_SCHEMA, "ros2msg", schemas.CYCLE_STATE_TEXT.encode()
        )
        rx = w.register_channel(schemas.TOPIC_CAN_RX, "cdr", fs)
        tx = w.register_channel(schemas.TOPIC_CAN_TX, "cdr", fs)
        st_ch = w.register_channel(schemas.TOPIC_STATE, "cdr", ss)
        other = 0
        if extra_topic:
            js = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data\n")
            other = w.register_channel("/chatter", "cdr", js)
        for k in range(200):
            t = k * 1_000_000
            w.add_message(tx, t, frames.cdr(t, _frame(k)), t)
            w.add_message(rx, t + 1, frames.cdr(t + 1, _frame(k + 1)), t + 1)
            w.add_message(rx, t + 2, frames.cdr(t + 2, _frame(k + 2)), t + 2)
            w.add_message(st_ch, t, states.cdr(t, _state(k, 2, 3)), t)
            if other:
                w.add_message(other, t, b"\x00\x01\x00\x00\x03\x00\x00\x00hi\x00", t)
        w.finish()


def test_file_of_another_writer_with_interleaved_channels(tmp_path: Path) -> None:
    path = tmp_path / "foreign.mcap"
    _foreign(path, extra_topic=False)
    data = read_log(path)
    assert data.report.complete and (data.n, data.m) == (2, 3)
    assert (len(data.frames_tx), len(data.frames_rx), len(data.states)) == (200, 400, 200)
    assert data.frames_rx["id"][:4].tolist() == [
        _frame(1).arbitration_id,
        _frame(2).arbitration_id,
        _frame(2).arbitration_id,
        _frame(3).arbitration_id,
    ]
    assert data.frames_tx["t_ns"].tolist() == [k * 1_000_000 for k in range(200)]
    assert data.states["q"][10].tolist() == list(_state(10, 2, 3).q)


def test_unknown_schema_is_reported_or_refused_when_strict(tmp_path: Path) -> None:
    path = tmp_path / "other.mcap"
    _foreign(path, extra_topic=True)
    data = read_log(path)
    assert data.report.unknown == {"/chatter": "std_msgs/msg/String"}
    assert data.report.messages["/chatter"] == 200 and len(data.states) == 200
    assert "1 unknown channels ignored" in data.report.describe()
    with pytest.raises(LogReadError, match="/chatter has unknown schema std_msgs/msg/String"):
        read_log(path, strict=True)


def test_empty_log_gives_empty_arrays(tmp_path: Path) -> None:
    path = tmp_path / "empty.mcap"
    McapLogger(str(path), n=2, m=2, channel_name="c").close()
    data = read_log(path)
    assert len(data.states) == len(data.frames_rx) == 0 and data.events == []
    assert not data.report.truncated and data.report.summary_present


@pytest.fixture(scope="module")
def small_log(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    path = tmp_path_factory.mktemp("fuzz") / "small.mcap"
    _write(path, 120, flush_interval_s=0.02)
    return path.read_bytes()


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_fuzz_mutated_files_never_raise_anything_else(
    small_log: bytes, data: st.DataObject, tmp_path_factory: pytest.TempPathFactory
) -> None:
    raw = bytearray(small_log)
    for _ in range(data.draw(st.integers(1, 6))):
        where = data.draw(st.integers(0, len(raw) - 1))
        raw[where] = data.draw(st.integers(0, 255))
    if data.draw(st.booleans()):
        raw = raw[: data.draw(st.integers(0, len(raw)))]
    path = tmp_path_factory.mktemp("m") / "mutant.mcap"
    path.write_bytes(bytes(raw))
    try:
        result = read_log(path)
    except LogReadError as exc:
        assert "\n" not in str(exc)
        return
    assert len(result.states) <= 120
    result.report.describe()


def test_mcap_validates_the_writers_crcs(log_file: Path) -> None:
    with log_file.open("rb") as f:
        reader = make_reader(f, validate_crcs=True)
        assert sum(1 for _ in reader.iter_messages(log_time_order=False)) == 4 * CYCLES + 2


def test_fast_path_equals_mcap_ros2_on_every_message(tmp_path: Path) -> None:
    from mcap_ros2.decoder import DecoderFactory

    path = tmp_path / "small.mcap"
    _write(path, 150)
    data = read_log(path)
    seen = {"/psmc/state": 0, "/can/rx": 0, "/can/tx": 0}
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _s, channel, message, msg in reader.iter_decoded_messages(log_time_order=False):
            topic = channel.topic
            if topic == "/psmc/state":
                row = data.states[seen[topic]]
                assert row["stamp_ns"] == message.log_time
                for name, _typ, kind, _unit in CYCLE_STATE_FIELDS:
                    want = getattr(msg, name)
                    assert row[name].tolist() == (want if kind == "1" else list(want)), name
            elif topic in ("/can/rx", "/can/tx"):
                frames = data.frames_rx if topic == "/can/rx" else data.frames_tx
                row = frames[seen[topic]]
                assert row["t_ns"] == message.log_time
                assert (row["id"], row["dlc"]) == (msg.id, msg.dlc)
                assert (bool(row["is_rtr"]), bool(row["is_extended"]), bool(row["is_error"])) == (
                    msg.is_rtr,
                    msg.is_extended,
                    msg.is_error,
                )
                assert bytes(row["data"]) == bytes(msg.data)
            else:
                continue
            seen[topic] += 1
    assert seen == {"/psmc/state": 150, "/can/rx": 300, "/can/tx": 150}
