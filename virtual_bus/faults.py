"""Seeded, deterministic fault injection for the virtual CAN medium.

Specification (a list, e.g. under ``rig.bus_faults``; times are seconds of medium time)::

    - {kind: drop, ids: [0x181], probability: 0.5, start: 1.0, end: 2.0}
    - {kind: delay, id_range: [0x180, 0x1FF], delay: 0.0002}
    - {kind: corrupt, ids: [0x182], probability: 0.1}
    - {kind: bus_off, start: 3.0, end: 3.5}
    - {kind: babble, id: 0x001, start: 5.0, end: 5.1}          # back-to-back
    - {kind: babble, id: 0x7F0, rate: 2000.0, data: [1, 2]}    # 2000 frames/s

A frame is matched by ``ids`` and/or ``id_range`` (inclusive; neither = every id) and by the
half-open window ``[start, end)`` of its submission time. Random numbers come from one
``random.Random(seed)`` owned by the medium and are drawn in a fixed order: for each submitted
frame, for each matching ``drop``/``corrupt`` entry with probability < 1, in list order, one
draw (a drop ends the evaluation). In lockstep the submission order is deterministic, so the
outcome is too.

Error frames follow SocketCAN's conventions (``linux/can/error.h``): ``is_error_frame=True``,
standard id holding the error class, 8 data bytes.
"""

from __future__ import annotations

import functools
import math
import random
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Final, Literal, Self

import can

from cia402.frames import CAN_ERR_BUSOFF, CAN_ERR_RESTARTED
from virtual_bus.errors import SpecError
from virtual_bus.spec_keys import check_keys

if TYPE_CHECKING:
    from virtual_bus.medium import Medium, _Frame

NS_PER_S: Final = 1_000_000_000

# linux/can/error.h
CAN_ERR_PROT: Final = 0x00000008
CAN_ERR_BUSERROR: Final = 0x00000080
CAN_ERR_PROT_LOC_CRC_SEQ: Final = 0x08
CAN_ERR_DLC: Final = 8

ErrorKind = Literal["crc", "bus_off", "restarted"]


def error_frame(kind: ErrorKind) -> can.Message:
    """A SocketCAN-style error frame: ``crc`` (protocol error in the CRC sequence), ``bus_off``
    or ``restarted``."""
    data = bytearray(CAN_ERR_DLC)
    if kind == "crc":
        can_id = CAN_ERR_PROT | CAN_ERR_BUSERROR
        data[3] = CAN_ERR_PROT_LOC_CRC_SEQ
    elif kind == "bus_off":
        can_id = CAN_ERR_BUSOFF
    else:
        can_id = CAN_ERR_RESTARTED
    return can.Message(arbitration_id=can_id, is_extended_id=False, is_error_frame=True,
                       dlc=CAN_ERR_DLC, data=data)


# -- mapping helpers -------------------------------------------------------------------------

def _mapping(value: object, path: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise SpecError(path, f"expected a mapping, got {type(value).__name__}")
    return value


def _number(m: Mapping[str, Any], key: str, path: str, default: float | None) -> float | None:
    value = m.get(key, default)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise SpecError(f"{path}.{key}", f"expected a finite number, got {value!r}")
    return float(value)


def _can_id(value: object, path: str, extended: bool = False) -> int:
    limit = 0x1FFFFFFF if extended else 0x7FF
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= limit:
        raise SpecError(path, f"expected a CAN id 0..0x{limit:X}, got {value!r}")
    return value


@dataclass(frozen=True)
class Window:
    """Half-open activity window ``[start, end)`` in seconds of medium time."""

    start: float = 0.0
    end: float = math.inf

    @classmethod
    def from_mapping(cls, m: Mapping[str, Any], path: str, end_required: bool = False) -> Self:
        """Read ``start``/``end`` from a fault entry.

        :raises SpecError: negative start, end not after start, missing end when required.
        """
        start = _number(m, "start", path, 0.0)
        end = _number(m, "end", path, None)
        assert start is not None
        if start < 0:
            raise SpecError(f"{path}.start", "must be >= 0")
        if end is None:
            if end_required:
                raise SpecError(f"{path}.end", "missing (required for this kind)")
            end = math.inf
        elif end <= start:
            raise SpecError(f"{path}.end", f"must be after start ({start})")
        return cls(start, end)

    def bounds_ns(self, origin_ns: int) -> tuple[int, float]:
        """``(start_ns, end_ns)`` on a medium whose second 0 is ``origin_ns``."""
        end = math.inf if math.isinf(self.end) else origin_ns + round(self.end * NS_PER_S)
        return origin_ns + round(self.start * NS_PER_S), end


@dataclass(frozen=True)
class IdSelector:
    """Which frames a fault applies to: ``ids`` and/or an inclusive ``id_range``; neither = all."""

    ids: frozenset[int] | None = None
    id_range: tuple[int, int] | None = None

    @classmethod
    def from_mapping(cls, m: Mapping[str, Any], path: str) -> Self:
        """:raises SpecError: ids not a list of CAN ids, id_range not ``[lo, hi]`` with lo <= hi."""
        ids = m.get("ids")
        id_set = None
        if ids is not None:
            if not isinstance(ids, Sequence) or isinstance(ids, str) or not ids:
                raise SpecError(f"{path}.ids", "expected a non-empty list of CAN ids")
            id_set = frozenset(_can_id(v, f"{path}.ids[{i}]", True) for i, v in enumerate(ids))
        rng = m.get("id_range")
        id_range = None
        if rng is not None:
            if not isinstance(rng, Sequence) or isinstance(rng, str) or len(rng) != 2:
                raise SpecError(f"{path}.id_range", "expected [lowest, highest]")
            lo = _can_id(rng[0], f"{path}.id_range[0]", True)
            hi = _can_id(rng[1], f"{path}.id_range[1]", True)
            if lo > hi:
                raise SpecError(f"{path}.id_range", "lowest must not exceed highest")
            id_range = (lo, hi)
        return cls(id_set, id_range)

    def matches(self, can_id: int) -> bool:
        """True if the fault applies to ``can_id``."""
        if self.ids is None and self.id_range is None:
            return True
        if self.ids is not None and can_id in self.ids:
            return True
        return self.id_range is not None and self.id_range[0] <= can_id <= self.id_range[1]


def _probability(m: Mapping[str, Any], path: str) -> float:
    p = _number(m, "probability", path, 1.0)
    assert p is not None
    if not 0.0 <= p <= 1.0:
        raise SpecError(f"{path}.probability", "must be within 0..1")
    return p


_SELECT_KEYS: Final = {"kind", "ids", "id_range", "start", "end"}


@dataclass(frozen=True)
class _ChanceFault:
    """Frames that match, within the window, are hit with a probability."""

    select: IdSelector
    probability: float
    window: Window

    @classmethod
    def from_mapping(cls, m: Mapping[str, Any], path: str) -> Self:
        """:raises SpecError: on an invalid entry."""
        check_keys(m, path, _SELECT_KEYS | {"probability"})
        return cls(IdSelector.from_mapping(m, path), _probability(m, path),
                   Window.from_mapping(m, path))


@dataclass(frozen=True)
class DropFault(_ChanceFault):
    """Frames that match are lost before they reach the bus."""


@dataclass(frozen=True)
class DelayFault:
    """Frames that match enter arbitration ``delay`` seconds after they were sent."""

    select: IdSelector
    delay: float
    window: Window

    @classmethod
    def from_mapping(cls, m: Mapping[str, Any], path: str) -> Self:
        """:raises SpecError: on an invalid entry (delay missing or not > 0)."""
        check_keys(m, path, _SELECT_KEYS | {"delay"})
        delay = _number(m, "delay", path, None)
        if delay is None or delay <= 0:
            raise SpecError(f"{path}.delay", "required, seconds > 0")
        return cls(IdSelector.from_mapping(m, path), delay, Window.from_mapping(m, path))


@dataclass(frozen=True)
class CorruptFault(_ChanceFault):
    """Frames that match are destroyed on the wire: every port receives a CRC error frame
    (``CAN_ERR_PROT | CAN_ERR_BUSERROR``) instead; the frame is not retransmitted."""


@dataclass(frozen=True)
class BusOffFault:
    """The bus is off during the window: ``CAN_ERR_BUSOFF`` at the start, frames in the window
    are lost (python-can ``send`` raises), ``CAN_ERR_RESTARTED`` at the end."""

    window: Window

    @classmethod
    def from_mapping(cls, m: Mapping[str, Any], path: str) -> Self:
        """:raises SpecError: on an invalid entry (end is required)."""
        check_keys(m, path, {"kind", "start", "end"})
        return cls(Window.from_mapping(m, path, end_required=True))


@dataclass(frozen=True)
class BabbleFault:
    """A babbling node sends ``id`` during the window, back-to-back (``rate`` omitted) or at
    ``rate`` frames/s; with a low id it wins every arbitration and starves higher ids."""

    can_id: int
    extended: bool
    data: bytes
    rate: float | None
    window: Window

    @classmethod
    def from_mapping(cls, m: Mapping[str, Any], path: str) -> Self:
        """:raises SpecError: on an invalid entry."""
        check_keys(m, path, {"kind", "id", "extended", "data", "rate", "start", "end"})
        extended = m.get("extended", False)
        if not isinstance(extended, bool):
            raise SpecError(f"{path}.extended", "expected true or false")
        if "id" not in m:
            raise SpecError(f"{path}.id", "missing")
        can_id = _can_id(m["id"], f"{path}.id", extended)
        raw = m.get("data", [0] * 8)
        if (not isinstance(raw, Sequence) or isinstance(raw, str) or len(raw) > 8
                or any(isinstance(b, bool) or not isinstance(b, int) or not 0 <= b <= 255
                       for b in raw)):
            raise SpecError(f"{path}.data", "expected a list of at most 8 bytes 0..255")
        rate = _number(m, "rate", path, None)
        if rate is not None and rate <= 0:
            raise SpecError(f"{path}.rate", "must be > 0 frames/s")
        return cls(can_id, extended, bytes(raw), rate, Window.from_mapping(m, path))


FaultSpec = DropFault | DelayFault | CorruptFault | BusOffFault | BabbleFault

_KINDS: Final[dict[str, type[FaultSpec]]] = {
    "drop": DropFault, "delay": DelayFault, "corrupt": CorruptFault, "bus_off": BusOffFault,
    "babble": BabbleFault}


def fault_from_mapping(value: object, path: str) -> FaultSpec:
    """One fault entry (dispatch on ``kind``).

    :raises SpecError: unknown kind or invalid fields, with the dotted path.
    """
    m = _mapping(value, path)
    kind = m.get("kind")
    cls = _KINDS.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise SpecError(f"{path}.kind", f"expected one of {', '.join(_KINDS)}, got {kind!r}")
    return cls.from_mapping(m, path)


def faults_from_sequence(value: object, path: str) -> tuple[FaultSpec, ...]:
    """A list of fault entries, e.g. ``rig.bus_faults``.

    :raises SpecError: not a list, or an invalid entry (path ``<path>[i].<key>``).
    """
    if value is None:
        return ()
    if not isinstance(value, Sequence) or isinstance(value, str):
        raise SpecError(path, "expected a list of fault entries")
    return tuple(fault_from_mapping(item, f"{path}[{i}]") for i, item in enumerate(value))


class FaultInjector:
    """Applies fault specs to one medium; all methods run with the medium lock held.

    :param medium: the medium (its ``origin_ns`` is second 0 of the spec times).
    :param specs: the faults, in spec order.
    :param seed: seed of the ``random.Random`` this injector owns.
    """

    def __init__(self, medium: Medium, specs: Sequence[FaultSpec], seed: int) -> None:
        self._medium = medium
        self._rng = random.Random(seed)
        origin = medium.origin_ns
        self._per_frame: list[tuple[DropFault | DelayFault | CorruptFault, int, float]] = []
        self._babblers: list[tuple[BabbleFault, int, float]] = []
        for spec in specs:
            start, end = spec.window.bounds_ns(origin)
            if isinstance(spec, BusOffFault):
                medium.schedule_internal(start, functools.partial(self._bus_off, True, start))
                medium.schedule_internal(int(end),
                                         functools.partial(self._bus_off, False, int(end)))
            elif isinstance(spec, BabbleFault):
                self._babblers.append((spec, start, end))
                medium.schedule_internal(start, functools.partial(self._babble, spec, end))
            else:
                self._per_frame.append((spec, start, end))

    def on_submit(self, frame: _Frame, now_ns: int) -> int | None:
        """Decide a submitted frame's fate: ``None`` = dropped, else extra delay in ns (0 =
        none); marks ``frame.corrupt``."""
        can_id = frame.msg.arbitration_id
        delay = 0
        rng = self._rng
        for spec, start, end in self._per_frame:
            if not start <= now_ns < end or not spec.select.matches(can_id):
                continue
            if isinstance(spec, DelayFault):
                delay += round(spec.delay * NS_PER_S)
                continue
            assert isinstance(spec, (DropFault, CorruptFault))
            hit = spec.probability >= 1.0 or rng.random() < spec.probability
            if hit and isinstance(spec, DropFault):
                return None
            if hit:
                frame.corrupt = True
        return delay

    def _bus_off(self, active: bool, t_ns: int) -> None:
        medium = self._medium
        medium.set_bus_off(active, t_ns)
        medium.deliver_error(error_frame("bus_off" if active else "restarted"), t_ns)
        if not active:
            for spec, start, end in self._babblers:
                if spec.rate is None and start <= t_ns < end:
                    self._send_babble(spec, t_ns)

    def _send_babble(self, spec: BabbleFault, t_ns: int) -> None:
        msg = can.Message(arbitration_id=spec.can_id, is_extended_id=spec.extended,
                          data=spec.data, channel=self._medium.name)
        self._medium.enqueue_internal(msg, t_ns, babble=spec.rate is None)

    def _babble(self, spec: BabbleFault, end_ns: float) -> None:
        t = self._medium.event_time_ns
        if t >= end_ns:
            return
        self._send_babble(spec, t)
        if spec.rate is not None:
            period = max(1, round(NS_PER_S / spec.rate))
            self._medium.schedule_internal(t + period,
                                           functools.partial(self._babble, spec, end_ns))

    def babble_ended(self, frame: _Frame, t_ns: int) -> None:
        """A back-to-back babble frame finished: queue the next one while its window lasts."""
        for spec, _start, end in self._babblers:
            if spec.rate is None and spec.can_id == frame.msg.arbitration_id and t_ns < end:
                self._send_babble(spec, t_ns)
                return
