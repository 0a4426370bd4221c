"""``--export``: raw frames through python-can's writers, read back by python-can's readers."""

from __future__ import annotations

from pathlib import Path

import can
import pytest
from replay_fixtures import CHANNEL, Expected, write_pulse_log

from psmc_hil.replay.export import ExportError, channel_name, export_frames, messages
from psmc_hil.replay.reader import LogData, read_log

#: 600 cycles, 3000 frames: enough for every format, quick to write and read back.
SHORT = Expected(cycles=600)
READERS = {
    "log": can.CanutilsLogReader,
    "asc": can.ASCReader,
    "blf": can.BLFReader,
    "trc": can.TRCReader,
    "csv": can.CSVReader,
}
#: Formats that store the direction (csv has no column for it).
WITH_DIRECTION = {"log", "asc", "blf", "trc"}
#: Formats whose reader gives times relative to the start of the measurement.
RELATIVE_TIME = {"asc", "blf"}
#: Time resolution of each format, s (trc: 0.1 µs in ms with 3 decimals = 1 µs).
RESOLUTION = {"log": 1e-6, "asc": 1e-6, "blf": 1e-6, "trc": 1e-6, "csv": 1e-6}


@pytest.fixture(scope="module")
def pulse(tmp_path_factory: pytest.TempPathFactory) -> LogData:
    path = tmp_path_factory.mktemp("export") / "pulse.mcap"
    write_pulse_log(path, SHORT)
    return read_log(path)


@pytest.fixture(scope="module")
def originals(pulse: LogData) -> list[can.Message]:
    return list(messages(pulse.frames_rx, pulse.frames_tx, CHANNEL))


def test_messages_merge_both_directions_in_time_order(originals: list[can.Message]) -> None:
    assert len(originals) == SHORT.cycles * 5
    times = [m.timestamp for m in originals]
    assert times == sorted(times)
    first = originals[:5]
    assert [m.arbitration_id for m in first] == [0x80, 0x181, 0x182, 0x201, 0x202]
    assert [m.is_rx for m in first] == [False, True, True, False, False]
    assert first[0].timestamp == pytest.approx(1.0)
    assert first[1].data == bytes.fromhex("370278ecff7f2100")
    assert first[3].dlc == 4 and len(first[3].data) == 4
    assert all(m.channel == CHANNEL for m in first)


def test_channel_from_run_metadata_then_config() -> None:
    assert channel_name({"psmc_hil.run": {"channel": "can1"}}) == "can1"
    config = {"psmc_hil.config": {"yaml": "bus: {interface: socketcan, channel: can7}\n"}}
    assert channel_name(config) == "can7"
    assert channel_name({}) is None


@pytest.mark.parametrize("fmt", sorted(READERS))
def test_export_round_trip(
    fmt: str, pulse: LogData, originals: list[can.Message], tmp_path: Path
) -> None:
    out = tmp_path / f"frames.{fmt}"
    assert export_frames(pulse, fmt, out) == len(originals)
    back = list(READERS[fmt](out))
    assert len(back) == len(originals)
    t0_back, t0 = back[0].timestamp, originals[0].timestamp
    for a, b in zip(originals, back, strict=True):
        assert b.arbitration_id == a.arbitration_id
        assert b.is_extended_id == a.is_extended_id
        assert b.dlc == a.dlc
        assert bytes(b.data) == bytes(a.data)
        if fmt in RELATIVE_TIME:
            assert b.timestamp - t0_back == pytest.approx(a.timestamp - t0, abs=RESOLUTION[fmt])
        else:
            assert b.timestamp == pytest.approx(a.timestamp, abs=RESOLUTION[fmt])
        if fmt in WITH_DIRECTION:
            assert b.is_rx == a.is_rx
    if fmt == "log":
        assert {m.channel for m in back} == {CHANNEL}


def test_format_name_is_case_insensitive_and_may_have_a_dot(pulse: LogData, tmp_path: Path) -> None:
    assert export_frames(pulse, ".LOG", tmp_path / "x.log") == SHORT.cycles * 5


def test_unknown_format_names_the_known_ones(pulse: LogData, tmp_path: Path) -> None:
    with pytest.raises(ExportError, match="use one of log, asc, blf, trc, csv"):
        export_frames(pulse, "mf4", tmp_path / "x.mf4")
    assert not (tmp_path / "x.mf4").exists()


def test_unwritable_output_raises_oserror(pulse: LogData, tmp_path: Path) -> None:
    with pytest.raises(OSError):
        export_frames(pulse, "log", tmp_path / "missing-dir" / "x.log")
