"""The python-can log plug-in: can.LogReader, can.Logger, can.player and can.logger on .mcap."""

from __future__ import annotations

import io
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest
from replay_fixtures import CHANNEL, Expected, write_pulse_log

from psmc_hil.replay.canio import DEFAULT_CHANNEL, McapFrameReader, McapFrameWriter
from psmc_hil.replay.reader import LogReadError, read_log


def _sample(count: int = 20) -> list[can.Message]:
    return [
        can.Message(
            timestamp=100.0 + k * 0.001,
            arbitration_id=0x100 + k if k % 3 else 0x18FF0000 + k,
            is_extended_id=not k % 3,
            is_remote_frame=k == 5,
            dlc=k % 9,
            data=b"" if k == 5 else bytes(range(k % 9)),
            is_rx=k % 2 == 0,
            channel="vcan3",
        )
        for k in range(count)
    ]


def test_entry_points_reach_the_plugin(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    writer = can.Logger(path)
    assert isinstance(writer, McapFrameWriter)
    writer.stop()
    assert isinstance(can.LogReader(path), McapFrameReader)


def test_logger_and_log_reader_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "round.mcap"
    sent = _sample()
    with can.Logger(path) as writer:
        for msg in sent:
            writer.on_message_received(msg)
    with can.LogReader(path) as reader:
        back = list(reader)
    assert len(back) == len(sent)
    for a, b in zip(sent, back, strict=True):
        assert a.equals(b, timestamp_delta=1e-9), (a, b)
        assert b.is_rx == a.is_rx
        assert b.channel == "vcan3"
    # The file is a gateway log: psmc-hil's reader sees the two topics.
    log = read_log(path)
    assert log.report.complete
    assert len(log.frames_rx) == 10 and len(log.frames_tx) == 10
    assert log.metadata["psmc_hil.run"]["channel"] == "vcan3"


def test_log_reader_on_a_gateway_log(tmp_path: Path) -> None:
    path = tmp_path / "pulse.mcap"
    write_pulse_log(path)
    messages = list(can.LogReader(path))
    assert len(messages) == Expected().frames
    assert [m.arbitration_id for m in messages[:5]] == [0x80, 0x181, 0x182, 0x201, 0x202]
    assert [m.is_rx for m in messages[:5]] == [False, True, True, False, False]
    assert {m.channel for m in messages[:50]} == {CHANNEL}
    times = [m.timestamp for m in messages]
    assert times == sorted(times)


def test_writer_channel_option_and_default(tmp_path: Path) -> None:
    named = tmp_path / "named.mcap"
    with McapFrameWriter(named, channel="can9") as writer:
        writer.on_message_received(can.Message(timestamp=1.0, arbitration_id=1, channel=None))
    assert next(iter(McapFrameReader(named))).channel == "can9"
    numbered = tmp_path / "numbered.mcap"
    with McapFrameWriter(numbered) as writer:
        writer.on_message_received(can.Message(timestamp=1.0, arbitration_id=1, channel=1))
    assert next(iter(McapFrameReader(numbered))).channel == "can1"
    empty = tmp_path / "empty.mcap"
    McapFrameWriter(empty).stop()
    log = read_log(empty)
    assert log.report.complete and len(log.frames_rx) == 0
    assert log.metadata["psmc_hil.run"]["channel"] == DEFAULT_CHANNEL


def test_writer_on_a_stream_leaves_it_open(tmp_path: Path) -> None:
    stream = io.BytesIO()
    with McapFrameWriter(stream, channel="can2") as writer:
        for msg in _sample(4):
            writer.on_message_received(msg)
    assert not stream.closed
    path = tmp_path / "stream.mcap"
    path.write_bytes(stream.getvalue())
    assert len(list(McapFrameReader(path))) == 4


def test_writer_keeps_time_monotonic(tmp_path: Path) -> None:
    path = tmp_path / "t.mcap"
    with McapFrameWriter(path) as writer:
        for t in (2.0, 1.0, 0.0, 3.0):
            writer.on_message_received(can.Message(timestamp=t, arbitration_id=7))
    assert [m.timestamp for m in McapFrameReader(path)] == [2.0, 2.0, 2.0, 3.0]


def test_writer_refuses_append_and_stop_is_idempotent(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="cannot be appended"):
        McapFrameWriter(tmp_path / "a.mcap", append=True)
    writer = McapFrameWriter(tmp_path / "b.mcap")
    writer.stop()
    writer.stop()
    writer.on_message_received(can.Message(arbitration_id=1))  # after stop: ignored
    assert len(read_log(tmp_path / "b.mcap").frames_tx) == 0


def test_reader_errors(tmp_path: Path) -> None:
    with pytest.raises(LogReadError, match="cannot open"):
        McapFrameReader(tmp_path / "missing.mcap")
    bad = tmp_path / "bad.mcap"
    bad.write_text("hello")
    with pytest.raises(ValueError, match="not an MCAP file"):
        can.LogReader(bad)


def test_reader_salvages_a_truncated_log(tmp_path: Path) -> None:
    path = tmp_path / "pulse.mcap"
    write_pulse_log(path)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    messages = list(McapFrameReader(cut))
    assert 0 < len(messages) < Expected().frames


def test_can_player_replays_a_log_on_the_virtual_interface(tmp_path: Path) -> None:
    path = tmp_path / "play.mcap"
    with can.Logger(path) as writer:
        for msg in _sample(12):
            writer.on_message_received(msg)
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "can.player",
            "-i",
            "virtual",
            "-c",
            "t",
            "-v",
            "--ignore-timestamps",
            str(path),
        ],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    lines = [line for line in result.stdout.splitlines() if line.startswith("Timestamp:")]
    assert len(lines) == 12
    assert "18ff0000" in lines[0].lower()
    assert "Channel: vcan3" in lines[1]


def test_can_logger_writes_an_mcap_file(tmp_path: Path) -> None:
    path = tmp_path / "logged.mcap"
    process = subprocess.Popen(
        [sys.executable, "-X", "faulthandler", "-m", "can.logger", "-i", "virtual", "-c", "t",
         "-f", str(path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert process.stdout is not None
        # The logger prints its start lines just before it creates the writer.
        assert process.stdout.readline().startswith("Connected to")
        assert process.stdout.readline().startswith("Can Logger")
        deadline = time.monotonic() + 30
        while not path.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)  # let it reach its receive loop, where SIGINT is handled
        process.send_signal(signal.SIGINT)
        try:
            _, err = process.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            # Seen in full-suite runs on a loaded machine only: the logger went on after
            # the SIGINT. A second one ends it; if that too is missed, its stacks are dumped
            # (faulthandler) into the failure.
            process.send_signal(signal.SIGINT)
            try:
                _, err = process.communicate(timeout=15)
            except subprocess.TimeoutExpired:
                process.send_signal(signal.SIGABRT)
                _, err = process.communicate(timeout=15)
                raise AssertionError(f"can.logger ignored two SIGINTs:\n{err[-4000:]}") from None
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 0, err
    log = read_log(path)
    assert log.report.complete
    assert len(log.frames_rx) == 0
