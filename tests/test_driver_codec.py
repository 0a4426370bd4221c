"""The cyclic codec and the per-drive decoder, without a bus (golden frames and a fuzz test)."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cia402.objects import is_disabling
from drivers.cia402 import codec
from drivers.cia402.drive import Cia402Drive, Counters, Feedback, Health, Phase
from drivers.cia402.settings import DriveSettings, JointConfig
from drivers.cia402.units import JointUnits
from drivers.errors import FrameError


class Events:
    """An EventSink that keeps what it is told."""

    def __init__(self) -> None:
        self.records: list[tuple[int, str, str]] = []

    def event(self, level: int, name: str, text: str) -> None:
        self.records.append((level, name, text))


def test_decode_tpdo1_golden() -> None:
    data = bytes.fromhex("3702785634129cff")
    assert codec.decode_tpdo1(data) == (0x0237, 0x12345678, -100)
    assert codec.decode_tpdo1(bytearray(data)) == (0x0237, 0x12345678, -100)


def test_decode_tpdo2_golden() -> None:
    assert codec.decode_tpdo2(bytes.fromhex("feffffff")) == -2


def test_encode_rpdo1_golden_into_preallocated_buffer() -> None:
    out = bytearray(4)
    codec.encode_rpdo1(0x000F, -100, out)
    assert out == bytes.fromhex("0f009cff")
    codec.encode_rpdo1(0x0080, 32767, out)
    assert out == bytes.fromhex("8000ff7f")


@pytest.mark.parametrize("length", [0, 4, 7, 9])
def test_tpdo1_of_wrong_length_is_refused(length: int) -> None:
    with pytest.raises(FrameError, match="TPDO1"):
        codec.decode_tpdo1(bytes(length))


def test_tpdo2_of_wrong_length_is_refused() -> None:
    with pytest.raises(FrameError, match="TPDO2"):
        codec.decode_tpdo2(bytes(8))


@pytest.mark.parametrize(("controlword", "permille"), [(0x10000, 0), (-1, 0), (0, 40000)])
def test_rpdo1_out_of_range_is_refused(controlword: int, permille: int) -> None:
    with pytest.raises(FrameError):
        codec.encode_rpdo1(controlword, permille, bytearray(4))


def test_rpdo1_into_short_buffer_is_refused() -> None:
    with pytest.raises(FrameError):
        codec.encode_rpdo1(0, 0, bytearray(3))


# --- the per-drive decoder ------------------------------------------------------------
JOINT = JointConfig("left", 1, 131072, 100.0, 1, 0.0, 30.0)


def make_drive(on_fault: str = "safe_stop") -> tuple[Cia402Drive, Feedback, Counters, Events]:
    feedback = Feedback(1)
    counters = Counters()
    events = Events()
    stops: list[Health] = []
    drive = Cia402Drive(
        0,
        JOINT,
        JointUnits(131072, 100.0, 1, 0.0, 1270),
        DriveSettings(on_fault=on_fault),  # type: ignore[arg-type]
        feedback,
        counters,
        events,
        stops.append,
    )
    return drive, feedback, counters, events


def tpdo1(statusword: int, position: int = 0, torque: int = 0) -> bytes:
    return struct.pack("<Hih", statusword, position, torque)


def test_tpdo1_updates_feedback_and_marks_fresh() -> None:
    drive, feedback, counters, _ = make_drive()
    drive.on_tpdo1(tpdo1(0x0237, 131072, 100), 1000)
    assert feedback.statusword == [0x0237]
    assert feedback.position_raw == [131072]
    assert feedback.q[0] == pytest.approx(2 * math.pi / 100)
    assert feedback.torque_actual_raw == [100]
    assert feedback.torque_actual[0] == pytest.approx(12.7)
    assert feedback.fresh == [True]
    assert feedback.fresh_count == 1
    drive.on_tpdo1(tpdo1(0x0237), 2000)
    assert feedback.fresh_count == 1  # one drive counts once per cycle
    feedback.begin_cycle()
    assert feedback.fresh == [False]
    assert counters.tpdo1 == 2


def test_frames_of_wrong_length_are_counted_and_not_decoded() -> None:
    drive, feedback, counters, _ = make_drive()
    drive.on_tpdo1(tpdo1(0x0237, 5), 0)
    drive.on_tpdo1(bytes(7), 1)
    drive.on_tpdo2(bytes(3), 2)
    drive.on_heartbeat(bytes(2), 3)
    drive.on_emcy(bytes(5), 4)
    assert counters.bad_length == 4
    assert feedback.position_raw == [5]
    assert drive.phase is Phase.OPERATING


frame_data = st.binary(min_size=0, max_size=8)


@settings(max_examples=300, deadline=None)
@given(
    frames=st.lists(
        st.tuples(st.sampled_from(["tpdo1", "tpdo2", "heartbeat", "emcy"]), frame_data),
        max_size=30,
    ),
    on_fault=st.sampled_from(["safe_stop", "reset"]),
)
def test_fuzzed_frames_never_raise_and_never_yield_non_finite_values(
    frames: list[tuple[str, bytes]], on_fault: str
) -> None:
    drive, feedback, _, _ = make_drive(on_fault)
    t_ns = 0
    for kind, data in frames:
        t_ns += 1_000_000
        getattr(drive, f"on_{kind}")(data, t_ns)
        data_out = drive.encode(1.0, t_ns)
        assert len(data_out) == 4
        drive.health(t_ns)
        assert all(math.isfinite(v) for v in feedback.q)
        assert all(math.isfinite(v) for v in feedback.torque_actual)


@settings(max_examples=300, deadline=None)
@given(data=frame_data)
def test_fuzzed_codec_raises_only_frame_error(data: bytes) -> None:
    for decode in (codec.decode_tpdo1, codec.decode_tpdo2):
        try:
            decoded = decode(data)
        except FrameError:
            continue
        values = decoded if isinstance(decoded, tuple) else (decoded,)
        assert all(isinstance(v, int) for v in values)


def test_only_genuinely_disabling_controlwords_count_as_disabling() -> None:
    """Bit 7 (fault reset) acts only in 'fault': 0x008F enables operation in any other state
    and 0x0087 switches on, so neither disables; 0x0080 (with disable voltage) does."""
    assert not is_disabling(0x008F) and not is_disabling(0x0087)
    assert not is_disabling(0x000F) and not is_disabling(0x0007)
    assert all(is_disabling(cw) for cw in (0x0000, 0x0002, 0x0006, 0x0080, 0x0082, 0x0086))
