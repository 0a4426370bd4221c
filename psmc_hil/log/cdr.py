"""CDR (XCDR1, little endian) encoding of the log's messages, and their numpy decoders.

A ``can_msgs/msg/Frame`` and a ``psmc_hil/msg/CycleState`` have a fixed size for a
whole run: the frame_id (the channel name) is constant, and the state's arrays have n
(Cartesian) or m (joint) entries. So each is laid out once (:class:`FixedLayout`):
every field's offset, its alignment padding (CDR aligns a primitive of size s to a
multiple of s counted from the end of the 4-byte encapsulation header ``00 01 00 00``),
and the constant sequence and string lengths. From one layout come

- one precompiled :class:`struct.Struct` that packs a whole MCAP Message record
  (opcode, length, channel id, sequence, log time, publish time, then the CDR payload)
  in one call on the loop thread (:class:`FrameEncoder`, :class:`CycleStateEncoder`);
- one numpy structured dtype over the same record, so a reader slices thousands of
  records with one ``np.frombuffer`` (``psmc_hil.replay.reader``), and validates them
  by the constant fields (:attr:`FixedLayout.constants`).

``rcl_interfaces/msg/Log`` carries strings and goes through the small general
:func:`encode_log` / :func:`decode_log`. :func:`probe_frame` and
:func:`probe_cycle_state` read the variable parts of one message so a reader can
build its layout.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any, Final, NamedTuple

import can
import numpy as np

from psmc_hil.errors import CdrError
from psmc_hil.log.records import CycleRecord
from psmc_hil.log.schemas import CYCLE_STATE_FIELDS

#: The encapsulation header: CDR_LE, options 0, read as a little-endian u32.
ENCAPSULATION_U32: Final = 0x0000_0100
#: MCAP Message record prefix: opcode u8, record length u64, channel id u16, sequence u32,
#: log time u64, publish time u64.
RECORD_PREFIX_FORMAT: Final = "BQHIQQ"
RECORD_PREFIX_SIZE: Final = struct.calcsize("<" + RECORD_PREFIX_FORMAT)
#: MCAP opcode of a Message record.
OPCODE_MESSAGE: Final = 0x05
#: Bytes of the Message record after opcode and length, before the payload.
_MESSAGE_FIXED: Final = RECORD_PREFIX_SIZE - 9
_NS: Final = 1_000_000_000

# ros2msg primitive → (struct code, size, numpy type)
_PRIMITIVES: Final[dict[str, tuple[str, int, str]]] = {
    "bool": ("?", 1, "?"),
    "uint8": ("B", 1, "u1"),
    "uint16": ("H", 2, "<u2"),
    "int16": ("h", 2, "<i2"),
    "uint32": ("I", 4, "<u4"),
    "int32": ("i", 4, "<i4"),
    "uint64": ("Q", 8, "<u8"),
    "int64": ("q", 8, "<i8"),
    "float64": ("d", 8, "<f8"),
}


@dataclass(frozen=True)
class NumpyField:
    """One decoded field of a fixed layout: offset from the start of the CDR payload."""

    name: str
    dtype: str
    shape: tuple[int, ...]
    offset: int


@dataclass(frozen=True)
class FixedLayout:
    """The compiled layout of one fixed-size CDR message.

    :param cdr_format: struct format of the payload (no byte-order prefix), pads explicit.
    :param cdr_size: payload bytes, encapsulation header included.
    :param fields: the data fields, with offsets from the payload start.
    :param constants: (offset, numpy type, value) of the fields that are the same in every
        message of the run (encapsulation, sequence and string lengths); a reader checks
        them to tell a record of this layout from anything else.
    """

    cdr_format: str
    cdr_size: int
    fields: tuple[NumpyField, ...]
    constants: tuple[tuple[int, str, int], ...]

    @property
    def record_size(self) -> int:
        """Bytes of one whole MCAP Message record (opcode and length included)."""
        return RECORD_PREFIX_SIZE + self.cdr_size

    def record_struct(self) -> struct.Struct:
        """The struct that packs one MCAP Message record with this payload."""
        return struct.Struct("<" + RECORD_PREFIX_FORMAT + self.cdr_format)

    def cdr_struct(self) -> struct.Struct:
        """The struct that packs the payload alone."""
        return struct.Struct("<" + self.cdr_format)

    def record_dtype(self) -> np.dtype[Any]:
        """numpy dtype of one MCAP Message record: prefix fields ``opcode``, ``length``,
        ``channel``, ``sequence``, ``log_time``, ``publish_time``; the data fields; and
        the constants as ``_c<i>``."""
        names = ["opcode", "length", "channel", "sequence", "log_time", "publish_time"]
        formats: list[Any] = ["u1", "<u8", "<u2", "<u4", "<u8", "<u8"]
        offsets = [0, 1, 9, 11, 15, 23]
        base = RECORD_PREFIX_SIZE
        for f in self.fields:
            names.append(f.name)
            formats.append((f.dtype, f.shape) if f.shape else f.dtype)
            offsets.append(base + f.offset)
        for i, (offset, dtype, _value) in enumerate(self.constants):
            names.append(f"_c{i}")
            formats.append(dtype)
            offsets.append(base + offset)
        return np.dtype(
            {"names": names, "formats": formats, "offsets": offsets, "itemsize": self.record_size}
        )


class _LayoutBuilder:
    """Accumulates fields in wire order, inserting CDR alignment padding."""

    def __init__(self) -> None:
        self._fmt = ["I"]  # the encapsulation header, packed as one little-endian u32
        self._offset = 4
        self._fields: list[NumpyField] = []
        self._constants: list[tuple[int, str, int]] = [(0, "<u4", ENCAPSULATION_U32)]

    def _align(self, size: int) -> None:
        pad = -(self._offset - 4) % size
        if pad:
            self._fmt.append(f"{pad}x")
            self._offset += pad

    def scalar(self, name: str, typ: str) -> None:
        code, size, np_type = _PRIMITIVES[typ]
        self._align(size)
        self._fields.append(NumpyField(name, np_type, (), self._offset))
        self._fmt.append(code)
        self._offset += size

    def fixed_bytes(self, name: str, count: int) -> None:
        """A ``uint8[count]`` array, packed from one bytes argument."""
        self._fields.append(NumpyField(name, "u1", (count,), self._offset))
        self._fmt.append(f"{count}s")
        self._offset += count

    def sequence(self, name: str, typ: str, count: int) -> None:
        """A ``typ[]`` of constant length ``count`` ≥ 1: u32 length, then the elements."""
        code, size, np_type = _PRIMITIVES[typ]
        self._align(4)
        self._constants.append((self._offset, "<u4", count))
        self._fmt.append("I")
        self._offset += 4
        self._align(size)
        self._fields.append(NumpyField(name, np_type, (count,), self._offset))
        self._fmt.append(f"{count}{code}")
        self._offset += count * size

    def string(self, value: bytes) -> None:
        """A constant string: u32 length (NUL included), bytes, NUL; not a data field."""
        self._align(4)
        self._constants.append((self._offset, "<u4", len(value) + 1))
        self._fmt.append(f"I{len(value) + 1}s")
        self._offset += 4 + len(value) + 1

    def header(self, frame_id: bytes) -> None:
        """``std_msgs/Header``: stamp (int32 sec, uint32 nanosec) and frame_id."""
        self.scalar("stamp_sec", "int32")
        self.scalar("stamp_nanosec", "uint32")
        self.string(frame_id)

    def build(self) -> FixedLayout:
        return FixedLayout(
            "".join(self._fmt), self._offset, tuple(self._fields), tuple(self._constants)
        )


def _frame_id_bytes(frame_id: str) -> bytes:
    raw = frame_id.encode("utf-8")
    if b"\0" in raw:
        raise CdrError(f"frame_id {frame_id!r} contains a NUL character")
    return raw


def frame_layout(frame_id: str) -> FixedLayout:
    """Layout of ``can_msgs/msg/Frame`` with a constant frame_id.

    :raises CdrError: frame_id contains NUL.
    """
    b = _LayoutBuilder()
    b.header(_frame_id_bytes(frame_id))
    b.scalar("id", "uint32")
    b.scalar("is_rtr", "bool")
    b.scalar("is_extended", "bool")
    b.scalar("is_error", "bool")
    b.scalar("dlc", "uint8")
    b.fixed_bytes("data", 8)
    return b.build()


def cycle_state_layout(n: int, m: int, frame_id: str) -> FixedLayout:
    """Layout of ``psmc_hil/msg/CycleState`` for n Cartesian dimensions and m joints.

    :raises CdrError: n or m below 1, or frame_id contains NUL.
    """
    if n < 1 or m < 1:
        raise CdrError(f"CycleState needs n >= 1 and m >= 1, got n={n}, m={m}")
    b = _LayoutBuilder()
    b.header(_frame_id_bytes(frame_id))
    for name, typ, kind, _unit in CYCLE_STATE_FIELDS:
        if kind == "1":
            b.scalar(name, typ)
        else:
            b.sequence(name, typ, n if kind == "n" else m)
    return b.build()


def _stamp(t_ns: int) -> tuple[int, int]:
    sec, nanosec = divmod(t_ns, _NS)
    return sec, nanosec


class FrameEncoder:
    """Packs ``can_msgs/msg/Frame`` messages with one precompiled struct.

    :param frame_id: the CAN channel name, constant for the run.
    :raises CdrError: frame_id contains NUL.
    """

    def __init__(self, frame_id: str) -> None:
        self.layout = frame_layout(frame_id)
        self._fid = _frame_id_bytes(frame_id)
        self._flen = len(self._fid) + 1
        self._record = self.layout.record_struct().pack
        self._cdr = self.layout.cdr_struct().pack
        self._length = self.layout.record_size - 9

    def record(self, channel_id: int, sequence: int, t_ns: int, msg: can.Message) -> bytes:
        """One MCAP Message record; log time = publish time = header.stamp = ``t_ns``.

        RT-safe (one ``struct.pack``). Data beyond 8 bytes (CAN FD) is not representable in
        ``uint8[8]`` and is cut.

        :raises struct.error: a field out of its range (t_ns beyond int32 seconds, id > 2³²).
        """
        sec, nanosec = divmod(t_ns, _NS)
        return self._record(
            OPCODE_MESSAGE,
            self._length,
            channel_id,
            sequence,
            t_ns,
            t_ns,
            ENCAPSULATION_U32,
            sec,
            nanosec,
            self._flen,
            self._fid,
            msg.arbitration_id,
            msg.is_remote_frame,
            msg.is_extended_id,
            msg.is_error_frame,
            msg.dlc,
            msg.data,  # struct's "8s" cuts or pads it to 8 bytes
        )

    def cdr(self, t_ns: int, msg: can.Message) -> bytes:
        """The CDR payload alone (for tests and for other writers)."""
        return self.record(0, 0, t_ns, msg)[RECORD_PREFIX_SIZE:]


class CycleStateEncoder:
    """Packs ``psmc_hil/msg/CycleState`` messages with one precompiled struct.

    :param n: Cartesian dimensions. :param m: joints.
    :param frame_id: the CAN channel name, constant for the run.
    :raises CdrError: n or m below 1, or frame_id contains NUL.
    """

    def __init__(self, n: int, m: int, frame_id: str) -> None:
        self.n = n
        self.m = m
        self.layout = cycle_state_layout(n, m, frame_id)
        self._fid = _frame_id_bytes(frame_id)
        self._flen = len(self._fid) + 1
        self._record = self.layout.record_struct().pack
        self._length = self.layout.record_size - 9

    def record(
        self, channel_id: int, sequence: int, t_ns: int, rec: CycleRecord, extra_flags: int = 0
    ) -> bytes:
        """One MCAP Message record of ``rec``; log time = publish time = header.stamp = t_ns.

        RT-safe (length checks and one ``struct.pack``).

        :param extra_flags: OR-ed into ``rec.flags`` on the wire (the logger's LOG_DROPS).
        :raises CdrError: a field of ``rec`` does not have n or m entries, or a value is out
            of its type's range.
        """
        # CYCLE_STATE_FIELDS in wire order, spelled out: a loop over the list made the encode
        # two to three times slower (compiled); tests/test_cycle_state_fields.py ties the two.
        n, m = self.n, self.m
        if not (
            len(rec.q) == m
            and len(rec.p) == n
            and len(rec.v) == n
            and len(rec.p_d) == n
            and len(rec.v_d) == n
            and len(rec.f_star) == n
            and len(rec.f) == n
            and len(rec.tau_star) == m
            and len(rec.tau) == m
            and len(rec.a) == n
            and len(rec.da) == n
            and len(rec.statusword) == m
            and len(rec.position_raw) == m
            and len(rec.torque_actual_raw) == m
            and len(rec.torque_cmd_raw) == m
        ):
            raise CdrError("CycleRecord does not fit the layout: " + "; ".join(rec.shape_errors()))
        sec, nanosec = divmod(t_ns, _NS)
        try:
            return self._record(
                OPCODE_MESSAGE,
                self._length,
                channel_id,
                sequence,
                t_ns,
                t_ns,
                ENCAPSULATION_U32,
                sec,
                nanosec,
                self._flen,
                self._fid,
                rec.cycle,
                rec.t,
                m,
                *rec.q,
                n,
                *rec.p,
                n,
                *rec.v,
                n,
                *rec.p_d,
                n,
                *rec.v_d,
                n,
                *rec.f_star,
                n,
                *rec.f,
                m,
                *rec.tau_star,
                m,
                *rec.tau,
                rec.kappa,
                n,
                *rec.a,
                n,
                *rec.da,
                m,
                *rec.statusword,
                m,
                *rec.position_raw,
                m,
                *rec.torque_actual_raw,
                m,
                *rec.torque_cmd_raw,
                rec.lateness_ns,
                rec.compute_ns,
                rec.feedback_ns,
                rec.flags | extra_flags,
            )
        except struct.error as exc:
            raise CdrError(f"CycleRecord value out of range: {exc}") from None

    def cdr(self, t_ns: int, rec: CycleRecord) -> bytes:
        """The CDR payload alone (for tests and for other writers)."""
        return self.record(0, 0, t_ns, rec)[RECORD_PREFIX_SIZE:]


# ---------------------------------------------------------------- general (strings) path


class _CdrWriter:
    def __init__(self) -> None:
        self._buf = bytearray(b"\x00\x01\x00\x00")

    def _align(self, size: int) -> None:
        self._buf.extend(b"\0" * (-(len(self._buf) - 4) % size))

    def put(self, code: str, size: int, value: int) -> None:
        self._align(size)
        self._buf.extend(struct.pack("<" + code, value))

    def string(self, value: str) -> None:
        raw = value.encode("utf-8", "replace").replace(b"\0", b"?")
        self.put("I", 4, len(raw) + 1)
        self._buf.extend(raw)
        self._buf.append(0)

    def getvalue(self) -> bytes:
        return bytes(self._buf)


class _CdrReader:
    def __init__(self, data: bytes | memoryview) -> None:
        if len(data) < 4 or data[0] != 0 or data[1] != 1:
            raise CdrError("not a little-endian CDR payload")
        self._data = data
        self._pos = 4

    def get(self, code: str, size: int) -> int:
        """One aligned integer primitive (struct code, size in bytes)."""
        self._pos += -(self._pos - 4) % size
        end = self._pos + size
        if end > len(self._data):
            raise CdrError("CDR payload ends early")
        (value,) = struct.unpack_from("<" + code, self._data, self._pos)
        self._pos = end
        return int(value)

    def skip(self, size: int) -> None:
        """Skip one aligned primitive of ``size`` bytes (e.g. a float64)."""
        self._pos += -(self._pos - 4) % size + size
        if self._pos > len(self._data):
            raise CdrError("CDR payload ends early")

    def string(self) -> str:
        length = self.get("I", 4)
        end = self._pos + length
        if end > len(self._data):
            raise CdrError("CDR string runs past the payload")
        raw = bytes(self._data[self._pos : end])
        self._pos = end
        return raw.rstrip(b"\0").decode("utf-8", "replace")

    def skip_sequence(self, size: int) -> int:
        count = self.get("I", 4)
        if count:
            self._pos += -(self._pos - 4) % size
            self._pos += count * size
            if self._pos > len(self._data):
                raise CdrError("CDR sequence runs past the payload")
        return count


class LogEntry(NamedTuple):
    """One decoded ``rcl_interfaces/msg/Log``."""

    stamp_ns: int
    level: int
    name: str
    msg: str
    file: str
    function: str
    line: int


def encode_log(
    t_ns: int,
    level: int,
    name: str,
    msg: str,
    file: str = "",
    function: str = "",
    line: int = 0,
) -> bytes:
    """CDR payload of one ``rcl_interfaces/msg/Log``. NUL characters become ``?``.

    :param t_ns: event time, ns (stamp). :param level: a ``LogLevel`` value.
    :raises CdrError: a value out of its type's range.
    """
    sec, nanosec = _stamp(t_ns)
    w = _CdrWriter()
    try:
        w.put("i", 4, sec)
        w.put("I", 4, nanosec)
        w.put("B", 1, level)
        w.string(name)
        w.string(msg)
        w.string(file)
        w.string(function)
        w.put("I", 4, line)
    except struct.error as exc:
        raise CdrError(f"Log value out of range: {exc}") from None
    return w.getvalue()


def decode_log(data: bytes | memoryview) -> LogEntry:
    """Decode one ``rcl_interfaces/msg/Log`` payload.

    :raises CdrError: the payload is not a Log message.
    """
    r = _CdrReader(data)
    sec = r.get("i", 4)
    nanosec = r.get("I", 4)
    level = r.get("B", 1)
    name = r.string()
    msg = r.string()
    file = r.string()
    function = r.string()
    line = r.get("I", 4)
    return LogEntry(sec * _NS + nanosec, level, name, msg, file, function, line)


def probe_frame(data: bytes | memoryview) -> str:
    """The frame_id of one ``can_msgs/msg/Frame`` payload (to build its layout).

    :raises CdrError: the payload is not a Frame.
    """
    r = _CdrReader(data)
    r.get("i", 4)
    r.get("I", 4)
    return r.string()


def probe_cycle_state(data: bytes | memoryview) -> tuple[str, int, int]:
    """(frame_id, n, m) of one ``psmc_hil/msg/CycleState`` payload (to build its layout).

    :raises CdrError: the payload is not a CycleState.
    """
    r = _CdrReader(data)
    r.get("i", 4)
    r.get("I", 4)
    frame_id = r.string()
    r.skip(8)  # cycle
    r.skip(8)  # t
    m = r.skip_sequence(8)
    n = r.skip_sequence(8)
    return frame_id, n, m
