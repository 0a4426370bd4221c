"""psmc_hil.log.cdr: every field decoded by mcap_ros2 (an independent CDR decoder) and by the
numpy layout equals what was encoded, bit for bit."""

from __future__ import annotations

import math
import struct

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap_ros2._dynamic import generate_dynamic

from psmc_hil.log import cdr, schemas
from psmc_hil.log.records import CycleRecord
from psmc_hil.log.schemas import CYCLE_STATE_FIELDS

FRAME_DECODE = generate_dynamic(schemas.FRAME_SCHEMA, schemas.FRAME_TEXT)[schemas.FRAME_SCHEMA]
STATE_DECODE = generate_dynamic(schemas.CYCLE_STATE_SCHEMA, schemas.CYCLE_STATE_TEXT)[
    schemas.CYCLE_STATE_SCHEMA
]
LOG_DECODE = generate_dynamic(schemas.LOG_SCHEMA, schemas.LOG_TEXT)[schemas.LOG_SCHEMA]

_RANGES = {
    "uint16": (0, 2**16 - 1),
    "int16": (-(2**15), 2**15 - 1),
    "int32": (-(2**31), 2**31 - 1),
    "uint32": (0, 2**32 - 1),
    "int64": (-(2**63), 2**63 - 1),
    "uint64": (0, 2**64 - 1),
}


def _bits(x: float) -> bytes:
    return struct.pack("<d", x)


def _same(a: object, b: object) -> bool:
    """Equality that is bit-exact for floats (NaN payloads and -0.0 included)."""
    if isinstance(a, float) or isinstance(b, float):
        return _bits(float(a)) == _bits(float(b))  # type: ignore[arg-type]
    return a == b


frames = st.builds(
    lambda ident, ext, rtr, err, data: can.Message(
        arbitration_id=ident if ext else ident & 0x7FF,
        is_extended_id=ext,
        is_remote_frame=rtr,
        is_error_frame=err,
        data=data,
    ),
    st.integers(0, 2**29 - 1),
    st.booleans(),
    st.booleans(),
    st.booleans(),
    st.binary(min_size=0, max_size=8),
)
times = st.integers(0, (2**31 - 1) * 10**9)


@settings(max_examples=60, deadline=None)
@given(msg=frames, t_ns=times, frame_id=st.text(max_size=12).filter(lambda s: "\0" not in s))
def test_frame_fields_roundtrip_through_mcap_ros2(
    msg: can.Message, t_ns: int, frame_id: str
) -> None:
    payload = cdr.FrameEncoder(frame_id).cdr(t_ns, msg)
    decoded = FRAME_DECODE(payload)
    assert decoded.header.stamp.sec * 10**9 + decoded.header.stamp.nanosec == t_ns
    assert decoded.header.frame_id == frame_id
    assert decoded.id == msg.arbitration_id
    assert decoded.is_rtr == msg.is_remote_frame
    assert decoded.is_extended == msg.is_extended_id
    assert decoded.is_error == msg.is_error_frame
    assert decoded.dlc == msg.dlc
    assert bytes(decoded.data) == bytes(msg.data).ljust(8, b"\0")
    assert cdr.probe_frame(payload) == frame_id


def _random_record(draw: st.DrawFn, n: int, m: int) -> CycleRecord:
    rec = CycleRecord(n, m)
    floats = st.floats(allow_nan=True, allow_infinity=True, width=64)
    for name, typ, kind, _unit in CYCLE_STATE_FIELDS:
        size = {"1": 1, "n": n, "m": m}[kind]
        if typ == "float64":
            values = [draw(floats) for _ in range(size)]
        else:
            lo, hi = _RANGES[typ]
            values = [draw(st.integers(lo, hi)) for _ in range(size)]
        setattr(rec, name, values[0] if kind == "1" else values)
    return rec


@st.composite
def records(draw: st.DrawFn) -> tuple[CycleRecord, int]:
    n = draw(st.integers(1, 3))
    m = draw(st.integers(1, 4))
    return _random_record(draw, n, m), draw(times)


@settings(max_examples=60, deadline=None)
@given(case=records())
def test_cycle_state_every_field_roundtrips_through_mcap_ros2(
    case: tuple[CycleRecord, int],
) -> None:
    rec, t_ns = case
    payload = cdr.CycleStateEncoder(rec.n, rec.m, "can0").cdr(t_ns, rec)
    decoded = STATE_DECODE(payload)
    assert decoded.header.stamp.sec * 10**9 + decoded.header.stamp.nanosec == t_ns
    assert decoded.header.frame_id == "can0"
    for name, _typ, kind, _unit in CYCLE_STATE_FIELDS:
        want = getattr(rec, name)
        got = getattr(decoded, name)
        if kind == "1":
            assert _same(got, want), name
        else:
            assert len(got) == len(want), name
            assert all(_same(g, w) for g, w in zip(got, want, strict=True)), name
    assert cdr.probe_cycle_state(payload) == ("can0", rec.n, rec.m)


@settings(max_examples=30, deadline=None)
@given(case=records())
def test_numpy_layout_reads_what_struct_wrote(case: tuple[CycleRecord, int]) -> None:
    rec, t_ns = case
    enc = cdr.CycleStateEncoder(rec.n, rec.m, "vcan0")
    record = enc.record(3, 77, t_ns, rec)
    assert len(record) == enc.layout.record_size
    row = np.frombuffer(record, dtype=enc.layout.record_dtype())[0]
    assert (row["opcode"], row["channel"], row["sequence"]) == (cdr.OPCODE_MESSAGE, 3, 77)
    assert row["length"] == len(record) - 9
    assert row["log_time"] == row["publish_time"] == t_ns
    for i, (_offset, _dtype, value) in enumerate(enc.layout.constants):
        assert row[f"_c{i}"] == value
    for name, _typ, kind, _unit in CYCLE_STATE_FIELDS:
        want = getattr(rec, name)
        got = row[name].tolist()
        if kind == "1":
            assert _same(got, want), name
        else:
            assert all(_same(g, w) for g, w in zip(got, want, strict=True)), name


def test_log_message_roundtrips_through_both_decoders() -> None:
    payload = cdr.encode_log(
        12_000_000_345, 30, "watchdog.feedback", "no TPDO from node 2", "loop.py", "step", 123
    )
    decoded = LOG_DECODE(payload)
    assert (decoded.stamp.sec, decoded.stamp.nanosec) == (12, 345)
    assert (decoded.level, decoded.name, decoded.msg) == (
        30,
        "watchdog.feedback",
        "no TPDO from node 2",
    )
    assert (decoded.file, decoded.function, decoded.line) == ("loop.py", "step", 123)
    assert cdr.decode_log(payload) == cdr.LogEntry(
        12_000_000_345, 30, "watchdog.feedback", "no TPDO from node 2", "loop.py", "step", 123
    )


def test_log_text_with_nul_and_unicode_stays_decodable() -> None:
    payload = cdr.encode_log(0, 20, "drive.1", "κ < 1\0 after cut")
    assert LOG_DECODE(payload).msg == "κ < 1? after cut"


def test_frame_layout_is_aligned_as_cdr_says() -> None:
    layout = cdr.frame_layout("can0")
    offsets = {f.name: f.offset for f in layout.fields}
    # header: 4 encapsulation + 8 stamp + 4 length + 5 "can0\0" = 21 → id aligned to 24
    assert offsets["id"] == 24
    assert offsets["data"] == 32
    assert layout.cdr_size == 40


def test_cycle_state_record_that_does_not_fit_is_refused() -> None:
    enc = cdr.CycleStateEncoder(2, 2, "can0")
    rec = CycleRecord(2, 2)
    rec.q = [0.0, 1.0, 2.0]
    rec.p = [0.0]
    with pytest.raises(cdr.CdrError, match="q has 3 entries"):
        enc.record(3, 1, 0, rec)
    rec = CycleRecord(2, 2)
    rec.statusword = [70000, 0]
    with pytest.raises(cdr.CdrError, match="out of range"):
        enc.record(3, 1, 0, rec)


@pytest.mark.parametrize(
    "bad", [lambda: cdr.FrameEncoder("a\0b"), lambda: cdr.cycle_state_layout(0, 2, "x")]
)
def test_bad_layout_arguments_raise_cdr_error(bad: object) -> None:
    with pytest.raises(cdr.CdrError):
        bad()  # type: ignore[operator]


def test_decoders_refuse_garbage() -> None:
    with pytest.raises(cdr.CdrError):
        cdr.decode_log(b"\x00\x01\x00\x00\x01")
    with pytest.raises(cdr.CdrError):
        cdr.probe_cycle_state(b"\x01\x00\x00\x00" + bytes(40))
    with pytest.raises(cdr.CdrError):
        cdr.probe_frame(b"\x00\x01\x00\x00" + bytes(8) + b"\xff\xff\xff\x7f")


def test_nan_payload_survives_exactly() -> None:
    rec = CycleRecord(1, 1)
    weird = struct.unpack("<d", b"\x01\x00\x00\x00\x00\x00\xf8\x7f")[0]
    rec.kappa = weird
    rec.t = -0.0
    decoded = STATE_DECODE(cdr.CycleStateEncoder(1, 1, "c").cdr(5, rec))
    assert _bits(decoded.kappa) == _bits(weird)
    assert math.copysign(1.0, decoded.t) == -1.0
