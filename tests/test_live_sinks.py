"""McapLogger's sinks (psmc_hil.log.writer_process): each gets every channel, then every message the
writer writes (the record's data, its log time in the file); one that raises is dropped and
the log goes on; the live view's spec pickles (the writer may run in another process)."""

from __future__ import annotations

import pickle
from dataclasses import dataclass, field
from pathlib import Path

import can
from mcap.reader import make_reader

from psmc_hil.live.server import FoxgloveServerSpec
from psmc_hil.log.records import CycleRecord
from psmc_hil.log.schemas import LogLevel
from psmc_hil.log.writer import CHANNEL_EVENTS, McapLogger

OFFSET_NS = 1_700_000_000_000_000_000


@dataclass
class Recorder:
    """A sink and its own spec: what the writer handed over, in order."""

    fail_on: str = ""
    channels: list[tuple[object, ...]] = field(default_factory=list)
    messages: list[tuple[int, int, bytes]] = field(default_factory=list)
    closed: int = 0

    def open(self) -> Recorder:
        if self.fail_on == "open":
            raise OSError("port taken")
        return self

    def channel(self, *info: object) -> None:
        self.channels.append(info)

    def message(self, channel_id: int, log_time_ns: int, data: bytes) -> None:
        if self.fail_on == "message" and len(self.messages) == 3:
            raise RuntimeError("client gone")
        self.messages.append((channel_id, log_time_ns, data))

    def close(self) -> None:
        self.closed += 1


def _run(path: Path, *sinks: Recorder) -> McapLogger:
    logger = McapLogger(
        path, n=2, m=2, channel_name="vcan0", log_time_offset_ns=OFFSET_NS, sinks=sinks
    )
    logger.event(LogLevel.WARN, "test", "hello", 0)
    rec = CycleRecord(2, 2)
    for k in range(50):
        rec.cycle, rec.t = k, k * 1e-3
        logger.frame("rx", can.Message(arbitration_id=0x181, data=bytes([k] * 8)), k * 10**6)
        logger.state(rec, k * 10**6 + 500_000)
    logger.close()
    return logger


def _file(path: Path) -> tuple[list[tuple[object, ...]], list[tuple[int, int, bytes]]]:
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        channels = [
            (c.id, c.topic, c.message_encoding, summary.schemas[c.schema_id].name,
             summary.schemas[c.schema_id].encoding, summary.schemas[c.schema_id].data)
            for c in sorted(summary.channels.values(), key=lambda c: c.id)
        ]
        messages = [
            (m.channel_id, m.log_time, m.data)
            for _s, _c, m in reader.iter_messages(log_time_order=False)
        ]
    return channels, messages


def test_a_sink_gets_the_channels_and_messages_as_in_the_file(tmp_path: Path) -> None:
    sink = Recorder()
    logger = _run(tmp_path / "x.mcap", sink)
    channels, messages = _file(tmp_path / "x.mcap")
    assert sink.channels == channels
    assert sorted(sink.messages) == sorted(messages) and len(messages) == 101
    assert min(t for _c, t, _d in sink.messages) == OFFSET_NS  # log time as in the file
    assert sink.closed == 1 and not logger.close().errors


def test_a_sink_that_raises_is_dropped_and_the_log_goes_on(tmp_path: Path) -> None:
    """The writer closes a failed sink and says so in the log (a WARN event each), where an
    engineer reading it after the run finds it; the other sinks and the file go on."""
    good, bad, unopened = Recorder(), Recorder(fail_on="message"), Recorder(fail_on="open")
    stats = _run(tmp_path / "x.mcap", bad, unopened, good).close()
    _, messages = _file(tmp_path / "x.mcap")
    events = [data for channel, _t, data in messages if channel == CHANNEL_EVENTS]
    assert len(messages) == 101 + 2 and len(bad.messages) == 3
    assert b"sink Recorder failed and was dropped: OSError: port taken" in events[0]
    assert b"sink Recorder failed and was dropped: RuntimeError: client gone" in events[-1]
    # ``good`` opened after ``unopened`` failed: it has every message from then on (in write
    # order; the file keeps a chunk per channel).
    assert sorted(good.messages) == sorted(m for m in messages if b"port taken" not in m[2])
    assert bad.closed == 1 and good.closed == 1 and unopened.closed == 0
    assert not stats.errors


def test_the_live_view_spec_pickles() -> None:
    spec = FoxgloveServerSpec("127.0.0.1", 8765)
    assert pickle.loads(pickle.dumps(spec)) == spec
