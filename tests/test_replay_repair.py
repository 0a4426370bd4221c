"""A real lockstep gateway log, torn and damaged: ``replay --repair`` gives a complete,
indexed MCAP that mcap's seeking reader and mcap_ros2's decoder open; the salvage reports
what it lost (chunks, bytes, time span, missing messages) and reads around a damaged record
through the summary's chunk index; hostile files never give a traceback; exports carry the
real start date."""

from __future__ import annotations

import contextlib
import io
import json
import random
import re
import sys
from datetime import datetime
from pathlib import Path
from typing import Any

import pytest
from mcap.exceptions import McapError
from mcap.reader import SeekingReader, make_reader
from mcap_ros2.decoder import DecoderFactory

from psmc_hil.cli import main as psmc_hil_main
from psmc_hil.replay.cli import main
from psmc_hil.replay.reader import read_log

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tools"))
import log_damage

CONFIG = Path(__file__).resolve().parent.parent / "configs" / "virtual.yaml"


@pytest.fixture(scope="module")
def real_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """1 s of the default virtual rig in lockstep, as ``psmc-hil run`` writes it."""
    out = tmp_path_factory.mktemp("real") / "run.mcap"
    with contextlib.redirect_stdout(io.StringIO()):
        code = psmc_hil_main(
            ["run", "--config", str(CONFIG), "--virtual", "--duration", "1.0", "--out", str(out)]
        )
    assert code == 0
    return out


def _run(args: list[object]) -> tuple[int, str, str]:
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        code = main([str(a) for a in args])
    return code, stdout.getvalue(), stderr.getvalue()


def _one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert "Traceback" not in err
    assert lines and lines[-1].startswith("psmc-hil replay: error: "), err
    return lines[-1]


def _messages(path: Path) -> dict[str, list[tuple[int, int, int, bytes]]]:
    """Per topic, (log time, publish time, sequence, data) through mcap's seeking reader."""
    out: dict[str, list[tuple[int, int, int, bytes]]] = {}
    with path.open("rb") as f:
        reader = make_reader(f)
        assert isinstance(reader, SeekingReader)
        for _, channel, m in reader.iter_messages(log_time_order=False):
            row = (m.log_time, m.publish_time, m.sequence, m.data)
            out.setdefault(channel.topic, []).append(row)
    return out


def _chunk_spans(path: Path) -> list[tuple[int, int, int, int]]:
    """(offset, length, start, end) of every chunk, from the summary."""
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return [
        (c.chunk_start_offset, c.chunk_length, c.message_start_time, c.message_end_time)
        for c in summary.chunk_indexes
    ]


# ------------------------------------------------------------------ log time, exports


def test_lockstep_log_times_start_at_the_real_start(real_log: Path) -> None:
    data = read_log(real_log)
    start = datetime.fromisoformat(data.metadata["psmc_hil.run"]["start_time"])
    first = int(data.frames_tx["t_ns"].min())
    assert 0 <= first - start.timestamp() * 1e9 < 5e9  # not 1970: the run's real start
    # the experiment time axis is unchanged: 1 ms per cycle from scenario.t0 = -1 s
    assert data.states["t"][0] == pytest.approx(-1.0)
    assert data.states["t"][-1] == pytest.approx(-1.0 + 0.999)


@pytest.mark.parametrize(
    ("fmt", "pattern"),
    [
        ("asc", r"^Begin Triggerblock \w+ (\w+) (\d+) [\d:.]+ (\d{4})$"),
        ("trc", r"Start time: (.*)$"),
    ],
)
def test_asc_and_trc_headers_carry_the_real_start_date(
    real_log: Path, tmp_path: Path, fmt: str, pattern: str
) -> None:
    out = tmp_path / f"frames.{fmt}"
    code, stdout, _ = _run([real_log, "--export", fmt, out])
    assert code == 0 and stdout == ""  # --export prints no table
    header = "\n".join(out.read_text(encoding="utf-8").splitlines()[:12])
    found = re.search(pattern, header, re.MULTILINE)
    assert found is not None, header
    start = datetime.fromisoformat(read_log(real_log).metadata["psmc_hil.run"]["start_time"])
    assert str(start.year) in found.group(0) and "1970" not in header


# ------------------------------------------------------------------ repair


@pytest.mark.parametrize("share", [0.15, 0.4, 0.63, 0.9, 0.999])
def test_repair_of_a_torn_log_opens_in_mcap_and_holds_what_salvage_reads(
    real_log: Path, tmp_path: Path, share: float
) -> None:
    raw = real_log.read_bytes()
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(raw[: int(len(raw) * share)])
    with torn.open("rb") as f, pytest.raises(McapError):
        list(make_reader(f).iter_messages())  # what a kill -9'd log does to mcap today
    salvaged = read_log(torn).report.messages
    out = tmp_path / "repaired.mcap"
    code, _, err = _run(["--repair", torn, out])
    assert code == 0, err
    assert err.startswith(f"{out}: ")
    if share < 0.99:  # 0.999 cuts into the summary only: the data section is whole
        assert "input truncated" in err
    repaired = _messages(out)
    assert {t: len(v) for t, v in repaired.items()} == {t: n for t, n in salvaged.items() if n}
    full = _messages(real_log)
    for topic, messages in repaired.items():  # the very messages, unchanged, in order
        assert messages == full[topic][: len(messages)]
    with out.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.chunk_indexes and summary.statistics.chunk_count == len(
            summary.chunk_indexes
        )
        assert summary.statistics.message_count == sum(salvaged.values())
        decoded = sum(1 for _ in reader.iter_decoded_messages(log_time_order=False))
        metadata = {m.name for m in reader.iter_metadata()}
    assert decoded == sum(salvaged.values())
    assert {"psmc_hil.config", "psmc_hil.run"} <= metadata
    assert read_log(out).report.complete


def test_repair_of_a_damaged_log_leaves_out_the_bad_chunk_and_says_so(
    real_log: Path, tmp_path: Path
) -> None:
    raw = bytearray(real_log.read_bytes())
    offset, length, _, _ = _chunk_spans(real_log)[3]
    raw[offset + length // 2] ^= 0x40  # one flipped bit in the compressed records
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(raw))
    out = tmp_path / "repaired.mcap"
    code, _, err = _run(["--repair", bad, out])
    assert code == 0
    assert "lost: 1 chunk" in err
    counts = {t: len(v) for t, v in _messages(out).items()}
    assert counts == {t: n for t, n in read_log(bad).report.messages.items() if n}


def test_repair_refuses_to_write_over_its_input_or_an_existing_file(
    real_log: Path, tmp_path: Path
) -> None:
    code, _, err = _run(["--repair", real_log, real_log, "--force"])
    assert code == 2 and "is an input of this command" in _one_error_line(err)
    out = tmp_path / "out.mcap"
    out.write_bytes(b"keep me")
    code, _, err = _run(["--repair", real_log, out])
    assert code == 2 and "--force" in _one_error_line(err)
    assert out.read_bytes() == b"keep me"
    code, _, err = _run(["--repair", real_log, tmp_path / "out.csv"])
    assert code == 2 and "suffix" in _one_error_line(err)
    code, _, _ = _run(["--repair", real_log, out, "--force"])
    assert code == 0 and read_log(out).report.complete


@pytest.mark.parametrize("content", [b"", b"not an mcap file at all", b"\x89MCAP0\r\n"])
def test_repair_of_nothing_usable_is_one_error_line(
    tmp_path: Path, content: bytes
) -> None:
    source = tmp_path / "in.mcap"
    source.write_bytes(content)
    out = tmp_path / "out.mcap"
    code, _, err = _run(["--repair", source, out])
    assert code == 2
    _one_error_line(err)
    assert list(tmp_path.iterdir()) == [source]  # no OUT, no temporary file left behind


# ------------------------------------------------------------------ honest salvage


def test_a_bad_record_length_is_lost_data_read_around_through_the_index(
    real_log: Path, tmp_path: Path
) -> None:
    full = read_log(real_log)
    raw = bytearray(real_log.read_bytes())
    spans = _chunk_spans(real_log)
    offset, length, start, end = spans[4]
    raw[offset + 1 : offset + 9] = (length * 7).to_bytes(8, "little")  # the record length
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(raw))
    data = read_log(bad)
    report = data.report
    assert report.summary_present and not report.complete and report.damaged
    assert report.chunks_bad == 1 and report.bytes_lost >= length
    assert report.chunks_ok == len(spans) - 1  # every other chunk, through the index
    lost = sum(full.report.messages.values()) - sum(report.messages.values())
    assert lost > 0 and sum(report.messages_missing.values()) == lost
    t0, stamp0 = float(full.states["t"][0]), int(full.states["stamp_ns"][0])
    assert report.lost_spans == [
        pytest.approx((t0 + (start - stamp0) / 1e9, t0 + (end - stamp0) / 1e9))
    ]
    code, out, err = _run([bad, "--json"])
    assert code == 2
    doc = json.loads(out)
    assert doc["lost"]["chunks"] == 1 and doc["lost"]["bytes"] == report.bytes_lost
    assert sum(doc["lost"]["messages_missing"].values()) == lost
    assert "LOST 1 chunk" in _one_error_line(err)


def test_a_damaged_message_index_loses_nothing_when_the_file_has_a_chunk_index(
    real_log: Path, tmp_path: Path
) -> None:
    raw = bytearray(real_log.read_bytes())
    offset, length, _, _ = _chunk_spans(real_log)[2]
    index_at = offset + length  # the MessageIndex record after the chunk
    assert raw[index_at] == 0x07
    raw[index_at + 1 : index_at + 9] = (2**40).to_bytes(8, "little")
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(raw))
    report = read_log(bad).report
    assert report.messages == read_log(real_log).report.messages
    assert report.bytes_lost == 0 and report.complete and not report.damaged
    assert any("bad record" in p for p in report.problems)
    code, _, err = _run([bad])
    assert code == 0 and err == ""


def test_a_flipped_byte_in_a_frame_chunk_is_not_read_as_100_percent(
    real_log: Path, tmp_path: Path
) -> None:
    raw = bytearray(real_log.read_bytes())
    with real_log.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    rx = next(i for i, c in summary.channels.items() if c.topic == "/can/rx")
    chunk = next(c for c in summary.chunk_indexes if rx in c.message_index_offsets)
    raw[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0x01
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(raw))
    code, out, err = _run([bad])
    assert code == 2
    line = err.splitlines()[0]
    assert "of states (100 %)" in line and "% of all messages" in line
    assert re.search(r"missing \d+ of \d+ /can/rx messages", line), line
    rows = [row for row in out.splitlines() if row.startswith("LOST")]
    assert len(rows) == 3 and "/can/rx" in rows[2]


def _hostile_variants(raw: bytes) -> list[tuple[str, bytes]]:
    rng = random.Random(16)
    variants: list[tuple[str, bytes]] = [("empty", b""), ("text", b"hello\n" * 20)]
    variants.append(("magic only", raw[: log_damage.MAGIC_SIZE]))
    variants += [log_damage.random_flip(raw, rng) for _ in range(24)]
    variants += [log_damage.random_cut(raw, rng) for _ in range(6)]
    variants += [log_damage.random_zeros(raw, rng, max_size=4096) for _ in range(4)]
    return variants


def test_hostile_files_never_traceback_and_say_what_was_read_and_lost(
    real_log: Path, tmp_path: Path
) -> None:
    raw = real_log.read_bytes()
    full = read_log(real_log).report.messages
    for name, content in _hostile_variants(raw):
        path = tmp_path / "hostile.mcap"
        path.write_bytes(content)
        code, out, err = _run([path, "--json"])
        assert code in (0, 2), name
        assert "Traceback" not in err, name
        if code == 2:
            _one_error_line(err)
            continue
        doc: dict[str, Any] = json.loads(out)
        report = read_log(path).report
        got = sum(report.messages.values())
        if doc["lost"]["complete"]:
            assert err == "" and report.messages == full, name  # nothing lost: all there
        else:
            assert err.startswith("hostile.mcap: recovered "), name
            assert got < sum(full.values()) or report.truncated, name
