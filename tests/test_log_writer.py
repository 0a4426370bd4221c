"""psmc_hil.log.writer: McapLogger writes plain MCAP that mcap and mcap_ros2 read, never blocks
in real time, counts drops, survives a full disk and a kill -9."""

from __future__ import annotations

import contextlib
import errno
import io
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import can
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from recording_sink import RecordingSpec, calls

from psmc_hil.errors import ParameterError
from psmc_hil.log import schemas
from psmc_hil.log.cdr import CdrError
from psmc_hil.log.records import CycleRecord
from psmc_hil.log.schemas import CycleFlag, LogLevel
from psmc_hil.log.writer import LogWriteError, McapLogger, choose_compression
from psmc_hil.replay.reader import read_log

META = {
    "psmc_hil.run": {"version": "0.1.0", "clock": "simulated"},
    "psmc_hil.drives": {"node1.rated_torque_mNm": "1270", "node1.gear_ratio": "100"},
}


def _state(k: int) -> CycleRecord:
    rec = CycleRecord(2, 2)
    rec.cycle, rec.t = k, k * 1e-3
    rec.q = (0.1 * k, -0.2 * k)
    rec.p = (k * 1e-4, 0.5)
    rec.tau = (1.5, -2.5)
    rec.kappa = 0.75
    rec.statusword = (0x1237, 0x0237)
    rec.position_raw = (k, -k)
    rec.torque_cmd_raw = (-12, 13)
    rec.flags = int(CycleFlag.SATURATED)
    return rec


def _write_run(path: str | io.BytesIO, cycles: int, **kwargs: object) -> McapLogger:
    logger = McapLogger(path, n=2, m=2, channel_name="vcan0", metadata=META, **kwargs)  # type: ignore[arg-type]
    logger.event(LogLevel.INFO, "loop", "start", 0)
    for k in range(cycles):
        t = k * 1_000_000
        logger.frame("tx", can.Message(arbitration_id=0x80, data=b"", is_extended_id=False), t)
        logger.frame(
            "rx",
            can.Message(arbitration_id=0x181, data=bytes([k % 256] * 8), is_extended_id=False),
            t + 100_000,
        )
        logger.state(_state(k), t)
    return logger


def test_mcap_and_mcap_ros2_read_every_topic(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with _write_run(str(path), 300) as logger:
        logger.add_metadata("psmc_hil.config", {"yaml": "loop:\n  period: 0.001\n"})
    stats = logger.close()
    assert stats.written == {"/can/rx": 300, "/can/tx": 300, "/psmc/state": 300, "/events": 1}
    assert stats.dropped_total == 0 and stats.errors == ()
    assert stats.bytes == path.stat().st_size
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None
        assert summary.statistics is not None and summary.statistics.message_count == 901
        assert {s.name for s in summary.schemas.values()} == set(schemas.SCHEMAS)
        decoded: dict[str, list[tuple[Any, Any]]] = {}
        for _schema, channel, message, msg in reader.iter_decoded_messages(log_time_order=False):
            decoded.setdefault(channel.topic, []).append((message, msg))
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert metadata["psmc_hil.drives"] == META["psmc_hil.drives"]
    assert metadata["psmc_hil.config"]["yaml"].startswith("loop:")
    message, state = decoded["/psmc/state"][7]
    assert message.log_time == message.publish_time == 7_000_000
    assert (state.cycle, state.t, list(state.q)) == (7, 0.007, [0.1 * 7, -0.2 * 7])
    assert (list(state.statusword), list(state.torque_cmd_raw)) == ([0x1237, 0x0237], [-12, 13])
    assert state.header.frame_id == "vcan0" and state.flags == CycleFlag.SATURATED
    message, frame = decoded["/can/rx"][5]
    assert message.log_time == 5_100_000 and frame.id == 0x181 and frame.data == bytes([5] * 8)
    _, event = decoded["/events"][0]
    assert (event.level, event.name, event.msg) == (LogLevel.INFO, "loop", "start")


def test_chunks_close_by_log_time(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    _write_run(str(path), 2000, flush_interval_s=0.25).close()
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    spans = [c.message_end_time - c.message_start_time for c in summary.chunk_indexes]
    assert len(spans) >= 3 * 8  # rx, tx, states: 2 s / 0.25 s each
    assert max(spans) < 250_000_000


def test_lockstep_logs_are_byte_identical_from_a_thread_or_a_process(tmp_path: Path) -> None:
    a, b, c = tmp_path / "a.mcap", tmp_path / "b.mcap", tmp_path / "c.mcap"
    _write_run(str(a), 1500, queue_size=64).close()
    _write_run(str(b), 1500, queue_size=64).close()
    logger = _write_run(str(c), 1500, queue_size=64, writer="process")
    assert logger.writer_pid is not None
    logger.close()
    assert a.read_bytes() == b.read_bytes() == c.read_bytes()


@pytest.mark.parametrize("compression", ["none", "lz4"])
def test_log_time_offset_moves_log_times_and_indexes_but_not_the_data(
    tmp_path: Path, compression: str
) -> None:
    """Lockstep logs: log/publish time = offset + simulated stamp, in the records, chunk and
    message indexes and statistics; the message data (header stamps included) unchanged."""
    offset = 1_765_000_000_123_456_000  # 2025-12-06, ns
    plain, shifted = tmp_path / "plain.mcap", tmp_path / "shifted.mcap"
    _write_run(str(plain), 1200, compression=compression).close()
    _write_run(str(shifted), 1200, compression=compression, log_time_offset_ns=offset).close()

    def messages(path: Path) -> list[tuple[str, int, int, bytes]]:
        with path.open("rb") as f:
            return [
                (ch.topic, m.log_time, m.publish_time, m.data)
                for _, ch, m in make_reader(f).iter_messages(log_time_order=False)
            ]

    a, b = messages(plain), messages(shifted)
    assert len(a) == len(b) == 3601
    assert [(t, d) for t, _, _, d in a] == [(t, d) for t, _, _, d in b]
    assert all(lb == pb == la + offset for (_, la, _, _), (_, lb, pb, _) in zip(a, b, strict=True))
    with shifted.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_start_time == offset
        assert summary.statistics.message_end_time == offset + 1199 * 1_000_000 + 100_000
        assert all(c.message_start_time >= offset for c in summary.chunk_indexes)
        decoded = next(
            (m, msg) for _, ch, m, msg in reader.iter_decoded_messages(topics=["/psmc/state"])
        )
    message, state = decoded
    assert message.log_time == offset
    assert state.header.stamp.sec == 0 and state.header.stamp.nanosec == 0
    data = read_log(shifted)
    assert data.report.complete and data.states["stamp_ns"][0] == offset
    assert data.states["t"].tolist() == read_log(plain).states["t"].tolist()


def test_log_time_offset_out_of_range_is_a_parameter_error(tmp_path: Path) -> None:
    with pytest.raises(ParameterError, match="offset"):
        McapLogger(str(tmp_path / "x.mcap"), n=2, m=2, channel_name="c", log_time_offset_ns=-1)
    assert not (tmp_path / "x.mcap").exists()


@pytest.mark.parametrize("compression", ["none", "lz4", "zstd"])
def test_every_compression_reads_back(tmp_path: Path, compression: str) -> None:
    path = tmp_path / "run.mcap"
    _write_run(str(path), 50, compression=compression).close()
    data = read_log(path)
    assert data.report.complete and len(data.states) == 50


def test_realtime_drops_are_counted_flagged_and_reported(tmp_path: Path) -> None:
    path = tmp_path / "rt.mcap"
    logger = McapLogger(  # the writer is "slow": it takes nothing until released
        str(path), n=2, m=2, channel_name="vcan0", mode="realtime", queue_size=10, hold_writer=True
    )
    assert logger.writer_pid is not None  # the writer's own process
    for k in range(25):
        logger.state(_state(k), k * 1_000_000)
    assert logger.dropped == 15
    logger.release_writer()
    deadline = time.monotonic() + 30
    while logger.pending and time.monotonic() < deadline:
        time.sleep(0.005)
    logger.state(_state(25), 25_000_000)
    stats = logger.close()
    assert stats.dropped == {"/can/rx": 0, "/can/tx": 0, "/psmc/state": 15, "/events": 0}
    data = read_log(path)
    assert data.states["cycle"].tolist() == [*range(10), 25]
    flagged = data.states["flags"] & CycleFlag.LOG_DROPS
    assert flagged.tolist() == [0] * 10 + [CycleFlag.LOG_DROPS]
    warnings = [e for e in data.events if e.level == LogLevel.WARN and e.name == "logger"]
    assert len(warnings) == 1 and "15 messages dropped" in warnings[0].msg


def test_lockstep_never_drops_even_with_a_tiny_queue(tmp_path: Path) -> None:
    stats = _write_run(str(tmp_path / "x.mcap"), 3000, queue_size=4).close()
    assert stats.dropped_total == 0 and stats.written["/psmc/state"] == 3000


class _DiskFills(io.BytesIO):
    """A stream that fails with ENOSPC once it holds more than ``budget`` bytes."""

    def __init__(self, budget: int) -> None:
        super().__init__()
        self.budget = budget

    def write(self, data: bytes) -> int:  # type: ignore[override]
        if self.tell() + len(data) > self.budget:
            super().write(bytes(data)[: max(self.budget - self.tell(), 0)])  # a partial write
            raise OSError(errno.ENOSPC, "No space left on device")
        return super().write(data)


def test_full_disk_fails_softly_and_leaves_a_readable_file(tmp_path: Path) -> None:
    stream = _DiskFills(60_000)
    logger = _write_run(stream, 2000)
    stats = logger.close()
    assert logger.failed
    assert len(stats.errors) == 1 and "No space left on device" in stats.errors[0]
    assert stats.dropped_total > 0
    assert logger.close() is stats  # idempotent
    logger.state(_state(0), 0)  # no exception after the failure
    path = tmp_path / "cut.mcap"
    path.write_bytes(stream.getvalue())
    assert len(stream.getvalue()) == stats.bytes <= 60_000
    data = read_log(path)
    assert data.report.truncated and data.report.chunks_bad == 0
    assert len(data.states) > 0
    assert data.states["cycle"].tolist() == list(range(len(data.states)))


def test_dev_full_sets_failed_without_raising() -> None:
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full")
    try:
        logger = McapLogger("/dev/full", n=1, m=1, channel_name="c")
    except LogWriteError as exc:  # the header's flush already fails: a clear error at start
        assert "/dev/full" in str(exc)
        return
    rec = CycleRecord(1, 1)
    for k in range(600):
        logger.state(rec, k * 1_000_000)
    stats = logger.close()
    assert logger.failed and stats.errors


def test_bad_arguments_raise_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(LogWriteError, match="cannot create log"):
        McapLogger(str(tmp_path / "missing" / "x.mcap"), n=2, m=2, channel_name="c")
    with pytest.raises(ParameterError, match="mode"):
        McapLogger(str(tmp_path / "x.mcap"), n=2, m=2, channel_name="c", mode="fast")  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="compression"):
        choose_compression("brotli")  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="strings"):
        McapLogger(
            str(tmp_path / "y.mcap"),
            n=2,
            m=2,
            channel_name="c",
            metadata={"psmc_hil.run": {"start": 5}},  # type: ignore[dict-item]
        )
    with McapLogger(str(tmp_path / "z.mcap"), n=2, m=2, channel_name="c") as logger:
        with pytest.raises(CdrError):
            logger.state(CycleRecord(3, 2), 0)
        with pytest.raises(ParameterError, match="direction"):
            logger.frame("up", can.Message(), 0)  # type: ignore[arg-type]


def test_the_writer_process_reports_start_errors_and_leaves_no_ring_file(tmp_path: Path) -> None:
    def rings() -> list[str]:
        return [n for n in os.listdir("/dev/shm") if n.startswith(f"psmc-hil-log-{os.getpid()}-")]

    if not os.path.isdir("/dev/shm"):
        pytest.skip("no /dev/shm")
    with pytest.raises(LogWriteError, match="cannot create log"):
        McapLogger(
            str(tmp_path / "missing" / "x.mcap"), n=2, m=2, channel_name="c", mode="realtime"
        )
    logger = McapLogger(str(tmp_path / "x.mcap"), n=2, m=2, channel_name="c", mode="realtime")
    assert logger.writer_pid is not None and rings() == []  # removed once both sides mapped it
    logger.close()
    assert rings() == []


_STARTING = textwrap.dedent(
    """
    import sys
    from psmc_hil.log.writer import McapLogger
    McapLogger(sys.argv[1], n=2, m=2, channel_name="c", mode="realtime")
    """
)


def _maps_ring(pid: int) -> bool:
    with open(f"/proc/{pid}/maps", encoding="ascii", errors="replace") as f:
        return "psmc-hil-log" in f.read()


def _parent(pid: int) -> int:
    with open(f"/proc/{pid}/stat", encoding="ascii") as f:
        return int(f.read().rsplit(")", 1)[1].split()[1])


def _writer_of(gateway: int) -> int | None:
    """The log writer process of ``gateway`` (its forkserver's child) once it maps the ring."""
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        pid = int(entry)
        with contextlib.suppress(OSError, ValueError, IndexError):
            if _parent(_parent(pid)) == gateway and _maps_ring(pid):
                return pid
    return None


@pytest.mark.skipif(not os.path.isdir("/dev/shm"), reason="no /dev/shm")
def test_a_gateway_killed_while_its_writer_starts_leaves_no_ring_file(tmp_path: Path) -> None:
    """The log is a FIFO nobody reads: the writer process's start waits in its open, so the
    gateway is held between mapping the ring and the writer's "started" (deterministically);
    a kill -9 there leaves nothing in /dev/shm. Measured: killed before its writer reached
    the open, the writer later blocked in it for good (the test's reader had come and gone),
    and it and its forkserver outlived every test run; now the kill waits for the writer."""
    fifo = tmp_path / "held.mcap"
    os.mkfifo(fifo)
    child = subprocess.Popen([sys.executable, "-c", _STARTING, str(fifo)], stderr=subprocess.PIPE)
    writer = None
    try:
        deadline = time.monotonic() + 60
        while not _maps_ring(child.pid) or (writer := _writer_of(child.pid)) is None:
            assert child.poll() is None and time.monotonic() < deadline, "never mapped a ring"
            time.sleep(0.005)
        child.send_signal(signal.SIGKILL)
    finally:
        child.wait(10)
    left = [n for n in os.listdir("/dev/shm") if n.startswith(f"psmc-hil-log-{child.pid}-")]
    # Read and write: the orphaned writer's open succeeds whenever it comes, and the FIFO
    # never reads as ended before it does; drained until the writer has exited.
    reader = os.open(fifo, os.O_RDWR | os.O_NONBLOCK)
    try:
        deadline = time.monotonic() + 30
        while writer is not None and not _gone(writer) and time.monotonic() < deadline:
            with contextlib.suppress(BlockingIOError):
                while os.read(reader, 65536):
                    pass
            time.sleep(0.01)
        assert writer is None or _gone(writer), "the orphaned writer did not finish"
    finally:
        os.close(reader)
        for name in left:
            os.unlink(os.path.join("/dev/shm", name))
    assert left == []


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads /proc")
def test_a_writer_thread_shares_no_memory(tmp_path: Path) -> None:
    """Lockstep (a thread): the entries and the control words stay in this process; only a
    writer process maps a ring."""
    with McapLogger(str(tmp_path / "t.mcap"), n=2, m=2, channel_name="c") as logger:
        assert logger.writer_pid is None and not _maps_ring(os.getpid())
    with McapLogger(str(tmp_path / "p.mcap"), n=2, m=2, channel_name="c", writer="process"):
        assert _maps_ring(os.getpid())
    assert not _maps_ring(os.getpid())


def test_after_close_calls_are_counted_not_raised(tmp_path: Path) -> None:
    logger = _write_run(str(tmp_path / "x.mcap"), 3)
    stats = logger.close()
    logger.frame("rx", can.Message(), 1)
    logger.event(LogLevel.WARN, "x", "late", 1)
    assert logger.close() is stats and logger.dropped == 2


_CHILD = textwrap.dedent(
    """
    import sys, time, can
    from psmc_hil.log.records import CycleRecord
    from psmc_hil.log.writer import McapLogger
    logger = McapLogger(sys.argv[1], n=2, m=2, channel_name="vcan0", mode="realtime",
                        flush_interval_s=0.25)
    rec = CycleRecord(2, 2)
    sync = can.Message(arbitration_id=0x80, data=b"", is_extended_id=False)
    print("ready", logger.writer_pid, flush=True)
    k = 0
    next_t = time.monotonic_ns()
    while True:
        now = time.monotonic_ns()
        if now < next_t:
            time.sleep((next_t - now) / 1e9)
        t = time.monotonic_ns()
        for _ in range(5):
            logger.frame("tx", sync, t)
        rec.cycle = k
        logger.state(rec, t)
        k += 1
        next_t += 1_000_000
    """
)


def _gone(pid: int) -> bool:
    """The process has ended (a zombie counts: it runs no more)."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as f:
            return f.read().rsplit(")", 1)[1].split()[0] in ("Z", "X")
    except (FileNotFoundError, ProcessLookupError):  # gone before or while reading
        return True


def _wait_gone(pid: int, seconds: float) -> None:
    deadline = time.monotonic() + seconds
    while not _gone(pid):
        assert time.monotonic() < deadline, f"process {pid} still runs"
        time.sleep(0.01)


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads /proc")
@pytest.mark.parametrize("killed", ["gateway", "gateway and writer"])
def test_kill_minus_9_loses_at_most_half_a_second(tmp_path: Path, killed: str) -> None:
    """kill -9 of the gateway alone: the orphaned writer writes what it was given, says so in
    an ERROR event, finishes the file and ends by itself. Of both: the open chunks are lost,
    at most 0.5 s."""
    path = tmp_path / "killed.mcap"
    child = subprocess.Popen(
        [sys.executable, "-c", _CHILD, str(path)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert child.stdout is not None
        word, pid = child.stdout.readline().split()
        writer = int(pid)
        assert word == "ready"
        start = time.monotonic_ns()
        time.sleep(1.5)
        killed_at = time.monotonic_ns()
        if killed != "gateway":
            os.kill(writer, signal.SIGKILL)
        child.send_signal(signal.SIGKILL)
    finally:
        child.wait(10)
    _wait_gone(writer, 30)
    data = read_log(path)
    assert data.report.truncated == (killed != "gateway")
    stamps = data.states["stamp_ns"]
    assert len(stamps) > 0 and stamps[0] <= start + 500_000_000
    assert data.states["cycle"].tolist() == list(range(len(stamps)))  # nothing missing inside
    assert killed_at - int(stamps[-1]) <= 500_000_000
    if killed == "gateway":
        last = data.events[-1]
        assert last.level == LogLevel.ERROR and last.name == "logger"
        assert "ended without closing the log" in last.msg


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads /proc")
@pytest.mark.parametrize("mode", ["realtime", "lockstep"])
def test_a_killed_writer_process_fails_the_log_within_the_bound(tmp_path: Path, mode: str) -> None:
    path = tmp_path / "w.mcap"
    logger = McapLogger(
        str(path), n=2, m=2, channel_name="vcan0", mode=mode, writer="process"  # type: ignore[arg-type]
    )
    for k in range(600):
        logger.state(_state(k), k * 1_000_000)
    pid = logger.writer_pid
    assert pid is not None and not logger.failed
    os.kill(pid, signal.SIGKILL)
    _wait_gone(pid, 30)
    k = 600
    while not logger.failed:  # paced like a 1 kHz loop: log time no faster than wall time
        time.sleep(0.001)
        logger.state(_state(k), k * 1_000_000)
        k += 1
        assert k <= 600 + 251, "no log_failed within flush_interval of log time"
    stats = logger.close()
    assert any("log writer killed by signal 9" in e for e in stats.errors), stats.errors
    assert stats.dropped_total > 0
    assert sum(stats.written.values()) + stats.dropped_total == k
    data = read_log(path)  # what its complete chunks held
    assert data.report.truncated
    assert data.states["cycle"].tolist() == list(range(len(data.states)))
    assert len(data.states) == stats.written["/psmc/state"]


@pytest.mark.parametrize("writer", ["process", "thread"])
def test_sinks_get_every_channel_and_every_written_message(tmp_path: Path, writer: str) -> None:
    """Each sink runs where the writer runs: every channel first, then every message with the
    file's data and log time; a sink that raises is closed and dropped, the log goes on."""
    good, bad = tmp_path / "good.pickle", tmp_path / "bad.pickle"
    path = tmp_path / "s.mcap"
    offset = 1_000_000_000
    logger = _write_run(
        str(path),
        300,
        log_time_offset_ns=offset,
        sinks=[RecordingSpec(str(good)), RecordingSpec(str(bad), fail_after=5)],
        writer=writer,
    )
    assert (logger.writer_pid is not None) == (writer == "process")
    stats = logger.close()
    assert stats.dropped_total == 0 and stats.errors == ()
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        in_file: dict[int, list[tuple[int, bytes]]] = {}
        for _, channel, message in reader.iter_messages(log_time_order=True):
            in_file.setdefault(channel.id, []).append((message.log_time, message.data))
    recorded = calls(good)
    channels = [c for c in recorded if c[0] == "channel"]
    assert recorded[: len(channels)] == channels and recorded[-1] == ("close",)
    expected_channels = []
    for channel_id, channel in sorted(summary.channels.items()):
        schema = summary.schemas[channel.schema_id]
        expected_channels.append(
            ("channel", channel_id, channel.topic, channel.message_encoding, schema.name,
             schema.encoding, schema.data)
        )
    assert channels == expected_channels
    sent: dict[int, list[tuple[int, bytes]]] = {}
    for _, channel_id, log_time, data in recorded[len(channels) : -1]:
        sent.setdefault(channel_id, []).append((log_time, data))
    assert sent == in_file
    assert stats.written == {t: len(in_file[c]) for c, t in ((1, "/can/rx"), (2, "/can/tx"),
                                                            (3, "/psmc/state"), (4, "/events"))}
    broken = calls(bad)
    assert [c[0] for c in broken] == ["channel"] * 4 + ["message"] * 5 + ["close"]
    warnings = [e for e in read_log(path).events if e.level == LogLevel.WARN]
    assert len(warnings) == 1 and "sink RecordingSpec failed" not in warnings[0].msg
    assert "failed and was dropped: RuntimeError: sink broke" in warnings[0].msg


def test_message_indexes_point_at_their_messages(tmp_path: Path) -> None:
    from mcap.records import Chunk, MessageIndex
    from mcap.stream_reader import StreamReader, get_chunk_data_stream

    path = tmp_path / "run.mcap"
    _write_run(str(path), 700).close()
    checked = 0
    with path.open("rb") as f:
        records = list(StreamReader(f, emit_chunks=True).records)
    for i, record in enumerate(records):
        if not isinstance(record, Chunk):
            continue
        stream, _length = get_chunk_data_stream(record)
        data = stream.read(record.uncompressed_size)
        index = records[i + 1]
        assert isinstance(index, MessageIndex)
        for log_time, offset in index.records:
            assert data[offset] == 0x05  # a Message record
            channel = int.from_bytes(data[offset + 9 : offset + 11], "little")
            assert channel == index.channel_id
            assert int.from_bytes(data[offset + 15 : offset + 23], "little") == log_time
            checked += 1
    assert checked == 3 * 700 + 1
