"""Faults injected into simulated drives: specifications, their timeline and their state now.

Each fault is a frozen dataclass read from one YAML mapping (``rig.faults[i]`` or a hardware
``scenario.events[i]``) by :func:`drive_fault_from_mapping`; times are seconds from the start of
the scenario (:meth:`virtual_bus.rig.Rig.start_scenario`), windows are half-open ``[start, end)``.
``joint`` (index into ``joints:``) selects one drive; omitted, the fault hits every drive.

=================  ===========================================  ==============================
kind               keys                                         what the drive does
=================  ===========================================  ==============================
``power_cut``      start, end, mode (``voltage`` default |      torque output zero; see
                   ``undervoltage``), joint                     :class:`PowerCut`
``encoder_glitch`` start, increments, joint                     position jumps by ``increments``
                                                                for the first SYNC sample at or
                                                                after ``start``, then is right
``silent``         start, end, joint                            sends and receives no frame at
                                                                all (transceiver lost)
``overtemperature`` start, end, joint                           fault 0x4310 + EMCY at start; a
                                                                fault reset fails until ``end``
=================  ===========================================  ==============================
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Any, Self

from virtual_bus.errors import SpecError
from virtual_bus.spec_keys import check_keys

_NS_PER_S = 1_000_000_000


class PowerCutMode(Enum):
    """How a drive reacts to losing its power stage supply.

    ``VOLTAGE``: statusword bit 4 (*voltage enabled*) clears and bit 7 (warning) sets; the drive
    stays in its CiA 402 state (logic supply is separate, so *operation enabled* is kept) but
    produces no torque, and cannot switch on until the supply returns. When it returns, torque
    follows the commands again without any action of the host: the paper's torque cut.

    ``UNDERVOLTAGE``: as above, and a drive that is switched on (or enabled, or quick stopping)
    also raises fault 0x3220 (DC link undervoltage) with an EMCY; the host must reset the
    fault after the supply has returned and enable again.
    """

    VOLTAGE = "voltage"
    UNDERVOLTAGE = "undervoltage"


@dataclass(frozen=True)
class PowerCut:
    """Power-stage loss in ``[start, end)`` s."""

    start: float
    end: float
    mode: PowerCutMode = PowerCutMode.VOLTAGE
    joint: int | None = None

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any], path: str) -> Self:
        """Read ``{kind: power_cut, start, end, mode?, joint?}``.

        :raises SpecError: unknown key, missing or bad value.
        """
        check_keys(mapping, path, {"kind", "start", "end", "mode", "joint"})
        start, end = _window(mapping, path)
        raw_mode = mapping.get("mode", PowerCutMode.VOLTAGE.value)
        try:
            mode = PowerCutMode(raw_mode)
        except ValueError:
            names = ", ".join(m.value for m in PowerCutMode)
            raise SpecError(f"{path}.mode", f"must be one of {names}, got {raw_mode!r}") from None
        return cls(start, end, mode, _joint(mapping, path))


@dataclass(frozen=True)
class EncoderGlitch:
    """One encoder sample at or after ``start`` s is off by ``increments``."""

    start: float
    increments: int
    joint: int | None = None

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any], path: str) -> Self:
        """Read ``{kind: encoder_glitch, start, increments, joint?}``.

        :raises SpecError: unknown key, missing or bad value.
        """
        check_keys(mapping, path, {"kind", "start", "increments", "joint"})
        start = _time(mapping, path, "start")
        increments = _int(mapping, path, "increments")
        if increments == 0:
            raise SpecError(f"{path}.increments", "must not be 0")
        return cls(start, increments, _joint(mapping, path))


@dataclass(frozen=True)
class _Window:
    """A fault that lasts over ``[start, end)`` s, on one joint's drive or on all."""

    start: float
    end: float
    joint: int | None = None

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any], path: str) -> Self:
        """Read ``{kind, start, end, joint?}``.

        :raises SpecError: unknown key, missing or bad value.
        """
        check_keys(mapping, path, {"kind", "start", "end", "joint"})
        start, end = _window(mapping, path)
        return cls(start, end, _joint(mapping, path))


@dataclass(frozen=True)
class Silent(_Window):
    """The node sends and receives nothing in ``[start, end)`` s."""


@dataclass(frozen=True)
class Overtemperature(_Window):
    """The power stage is too hot in ``[start, end)`` s: fault 0x4310, reset refused until end."""


DriveFault = PowerCut | EncoderGlitch | Silent | Overtemperature

#: ``kind`` → specification class.
DRIVE_FAULT_KINDS: dict[
    str, type[PowerCut] | type[EncoderGlitch] | type[Silent] | type[Overtemperature]
] = {
    "power_cut": PowerCut,
    "encoder_glitch": EncoderGlitch,
    "silent": Silent,
    "overtemperature": Overtemperature,
}


def drive_fault_from_mapping(mapping: Any, path: str) -> DriveFault:
    """Read one drive fault; its ``kind`` key selects the type.

    :param mapping: the YAML mapping.
    :param path: its dotted key path, e.g. ``rig.faults[0]``.
    :raises SpecError: not a mapping, unknown kind, or a bad value.
    """
    if not isinstance(mapping, Mapping):
        raise SpecError(path, "must be a mapping")
    kind = mapping.get("kind")
    spec_type = DRIVE_FAULT_KINDS.get(kind) if isinstance(kind, str) else None
    if spec_type is None:
        names = ", ".join(sorted(DRIVE_FAULT_KINDS))
        raise SpecError(f"{path}.kind", f"must be one of {names}, got {kind!r}")
    return spec_type.from_mapping(mapping, path)


def fault_applies(fault: DriveFault, joint: int) -> bool:
    """``True`` when ``fault`` hits the drive of joint index ``joint``."""
    return fault.joint is None or fault.joint == joint


class FaultTimeline:
    """The faults of one drive placed on its clock (pure; RT-safe queries).

    :param faults: the drive's faults (already filtered by joint).
    :param origin_ns: clock time of scenario time 0, ns.
    """

    def __init__(self, faults: Sequence[DriveFault], origin_ns: int) -> None:
        self._cuts = [
            (_ns(f.start, origin_ns), _ns(f.end, origin_ns), f.mode)
            for f in faults
            if isinstance(f, PowerCut)
        ]
        self._silent = [
            (_ns(f.start, origin_ns), _ns(f.end, origin_ns))
            for f in faults
            if isinstance(f, Silent)
        ]
        self._hot = [
            (_ns(f.start, origin_ns), _ns(f.end, origin_ns))
            for f in faults
            if isinstance(f, Overtemperature)
        ]
        self._glitches = sorted(
            (_ns(f.start, origin_ns), f.increments) for f in faults if isinstance(f, EncoderGlitch)
        )

    def boundaries(self) -> list[int]:
        """Sorted distinct clock times (ns) at which a window opens or closes."""
        times = {t for start, end, _ in self._cuts for t in (start, end)}
        times.update(t for window in (*self._silent, *self._hot) for t in window)
        return sorted(times)

    def power_cut(self, t_ns: int) -> PowerCutMode | None:
        """The power-cut mode active at ``t_ns`` (undervoltage wins over voltage), or ``None``."""
        active = [mode for start, end, mode in self._cuts if start <= t_ns < end]
        if not active:
            return None
        return PowerCutMode.UNDERVOLTAGE if PowerCutMode.UNDERVOLTAGE in active else active[0]

    def silent(self, t_ns: int) -> bool:
        """``True`` when the node is cut off the bus at ``t_ns``."""
        return any(start <= t_ns < end for start, end in self._silent)

    def overheated(self, t_ns: int) -> bool:
        """``True`` when the power stage is too hot at ``t_ns``."""
        return any(start <= t_ns < end for start, end in self._hot)

    def take_glitch(self, t_ns: int) -> int:
        """Increments to add to the sample taken at ``t_ns``; each glitch is used once."""
        total = 0
        while self._glitches and self._glitches[0][0] <= t_ns:
            total += self._glitches.pop(0)[1]
        return total


def _ns(t_s: float, origin_ns: int) -> int:
    return origin_ns + round(t_s * _NS_PER_S)


def _time(mapping: Mapping[str, Any], path: str, key: str) -> float:
    if key not in mapping:
        raise SpecError(f"{path}.{key}", "missing")
    value = mapping[key]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise SpecError(f"{path}.{key}", f"must be a number of seconds, got {value!r}")
    if not math.isfinite(value) or value < 0:
        raise SpecError(f"{path}.{key}", f"must be finite and >= 0, got {value!r}")
    return float(value)


def _window(mapping: Mapping[str, Any], path: str) -> tuple[float, float]:
    start = _time(mapping, path, "start")
    end = _time(mapping, path, "end")
    if end <= start:
        raise SpecError(f"{path}.end", f"must be after start ({start} s), got {end}")
    return start, end


def _int(mapping: Mapping[str, Any], path: str, key: str) -> int:
    if key not in mapping:
        raise SpecError(f"{path}.{key}", "missing")
    value = mapping[key]
    if isinstance(value, bool) or not isinstance(value, int):
        raise SpecError(f"{path}.{key}", f"must be an integer, got {value!r}")
    return value


def _joint(mapping: Mapping[str, Any], path: str) -> int | None:
    if "joint" not in mapping:
        return None
    joint = _int(mapping, path, "joint")
    if joint < 0:
        raise SpecError(f"{path}.joint", f"must be a joint index >= 0, got {joint}")
    return joint


class FaultState:
    """What the injected faults do to one drive now (RT-safe queries), and a broken mechanism."""

    def __init__(self) -> None:
        self.silent = False  #: cut off the bus: sends and receives nothing
        self.overheated = False  #: the power stage is too hot (fault 0x4310 until it cools)
        self.power_cut: PowerCutMode | None = None  #: the power stage supply is lost
        self.voltage = True  #: the DC link is up (statusword bit 4)
        self.blocked = False  #: the plant failed: no reset clears it

    def update(self, timeline: FaultTimeline, t_ns: int) -> None:
        """The fault windows of ``timeline`` at clock time ``t_ns``."""
        self.silent = timeline.silent(t_ns)
        self.overheated = timeline.overheated(t_ns)
        self.power_cut = timeline.power_cut(t_ns)
        self.voltage = self.power_cut is None

    def reset(self) -> None:
        """Power-on (NMT reset node): no window is open until the next update; still blocked."""
        self.silent = False
        self.overheated = False
        self.power_cut = None
        self.voltage = True

    @property
    def warning(self) -> bool:
        """Statusword bit 7: the supply is cut without a fault (:attr:`PowerCutMode.VOLTAGE`)."""
        return self.power_cut is PowerCutMode.VOLTAGE

    def cause_present(self) -> bool:
        """A fault cause is still there: a fault reset fails."""
        return self.overheated or self.blocked or self.power_cut is PowerCutMode.UNDERVOLTAGE
