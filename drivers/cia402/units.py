"""Drive units ↔ SI at the output axis, per joint.

Position: the drive reports motor encoder increments as an int32 that wraps;
the joint angle at the output axis (after the harmonic drive) is

    q = sign · 2π · n / (counts_per_rev · gear_ratio) + offset,

with n the multi-turn count tracked across int32 wraps, so q stays continuous.

Torque: the drive takes and reports torque in ‰ of the rated *motor* torque
0x6076 (mN·m). An output-axis torque τ needs the motor torque
τ / (gear_ratio · efficiency), so

    ‰ = sign · τ / (gear_ratio · efficiency) / (rated_mNm / 10⁶),

rounded and saturated to int16. The same factor converts back, so a round
trip returns τ to within half a ‰. The joint torque limit of the paper's
eq. 30 is applied before this conversion (see :mod:`drivers.cia402.drive`).
"""

from __future__ import annotations

import math
from typing import Final

from cia402 import units
from drivers.errors import DriveConfigError, UnitError

_INT32_SPAN: Final = 1 << 32
_INT32_HALF: Final = 1 << 31
_INT16_MIN: Final = -(1 << 15)
_INT16_MAX: Final = (1 << 15) - 1
_UINT16_MAX: Final = (1 << 16) - 1


def _require(condition: bool, what: str) -> None:
    if not condition:
        raise DriveConfigError(what)


class JointUnits:
    """Unit conversions of one joint, with the multi-turn position count.

    Not thread-safe; owned by the cyclic path. The conversions are RT-safe.

    :param counts_per_rev: motor encoder increments per motor revolution, > 0.
    :param gear_ratio: motor revolutions per output revolution, > 0.
    :param sign: +1 or −1; −1 when positive increments turn the joint negative.
    :param offset: output-axis angle at increment 0, rad.
    :param rated_torque_mNm: motor rated torque 0x6076, mN·m, > 0.
    :param efficiency: gear efficiency in (0, 1]; 1 to ignore it.
    :raises DriveConfigError: when a parameter is out of its domain.
    """

    __slots__ = (
        "_last_raw",
        "_permille_per_Nm",
        "_rad_per_count",
        "_turns",
        "counts_per_rev",
        "efficiency",
        "gear_ratio",
        "offset",
        "rated_torque_mNm",
        "sign",
    )

    def __init__(
        self,
        counts_per_rev: int,
        gear_ratio: float,
        sign: int,
        offset: float,
        rated_torque_mNm: int,
        efficiency: float = 1.0,
    ) -> None:
        _require(counts_per_rev > 0, f"counts_per_rev must be > 0, got {counts_per_rev}")
        _require(
            math.isfinite(gear_ratio) and gear_ratio > 0,
            f"gear_ratio must be > 0, got {gear_ratio}",
        )
        _require(sign in (1, -1), f"sign must be 1 or -1, got {sign}")
        _require(math.isfinite(offset), f"offset must be finite, got {offset}")
        _require(rated_torque_mNm > 0, f"rated torque must be > 0 mN·m, got {rated_torque_mNm}")
        _require(
            math.isfinite(efficiency) and 0.0 < efficiency <= 1.0,
            f"efficiency must be in (0, 1], got {efficiency}",
        )
        self.counts_per_rev = counts_per_rev
        self.gear_ratio = gear_ratio
        self.sign = sign
        self.offset = offset
        self.rated_torque_mNm = rated_torque_mNm
        self.efficiency = efficiency
        self._rad_per_count = units.rad_per_count(counts_per_rev, gear_ratio, sign)
        self._permille_per_Nm = units.permille_per_nm(
            gear_ratio, efficiency, rated_torque_mNm, sign
        )
        self._last_raw: int | None = None
        self._turns = 0

    # --- position ------------------------------------------------------------------
    def reset_tracking(self) -> None:
        """Forget the multi-turn count: the next sample is taken as it is."""
        self._last_raw = None
        self._turns = 0

    def angle(self, raw: int) -> float:
        """Joint angle from one position sample, tracking int32 wraps. RT-safe.

        Call once per received sample, in order: a step of more than 2³¹ increments
        between two samples cannot be told from a wrap.

        :param raw: position actual value 0x6064 as decoded (int32).
        :returns: output-axis angle, rad.
        """
        last = self._last_raw
        if last is not None:
            step = (raw - last) & 0xFFFFFFFF
            if step >= _INT32_HALF:
                step -= _INT32_SPAN
            if last + step != raw:
                # the sample crossed the int32 boundary: count the wrap
                self._turns += 1 if step > 0 else -1
        self._last_raw = raw
        return (raw + self._turns * _INT32_SPAN) * self._rad_per_count + self.offset

    def increments(self, angle: float) -> int:
        """The int32 increments a drive would report at an output-axis angle.

        The inverse of :meth:`angle` up to quantization (used by tests and tools).

        :param angle: output-axis angle, rad.
        :returns: increments wrapped to int32.
        :raises UnitError: when ``angle`` is not finite.
        """
        if not math.isfinite(angle):
            raise UnitError(f"angle must be finite, got {angle}")
        counts = round((angle - self.offset) / self._rad_per_count)
        return ((counts + _INT32_HALF) % _INT32_SPAN) - _INT32_HALF

    def rad_per_count(self) -> float:
        """Size of one increment at the output axis, rad (always > 0)."""
        return abs(self._rad_per_count)

    # --- torque --------------------------------------------------------------------
    def permille(self, torque: float) -> int:
        """Target torque 0x6071 for an output-axis torque. RT-safe.

        :param torque: output-axis torque, N·m.
        :returns: ‰ of the rated motor torque, rounded, saturated to int16.
        :raises UnitError: when ``torque`` is not finite.
        """
        value = torque * self._permille_per_Nm
        if not math.isfinite(value):
            raise UnitError(f"torque must be finite, got {torque}")
        permille = round(value)
        if permille > _INT16_MAX:
            return _INT16_MAX
        if permille < _INT16_MIN:
            return _INT16_MIN
        return permille

    def torque(self, permille: int) -> float:
        """Output-axis torque from a torque value in ‰ (e.g. torque actual 0x6077). RT-safe.

        :param permille: ‰ of the rated motor torque.
        :returns: output-axis torque, N·m.
        """
        return permille / self._permille_per_Nm

    def max_torque_permille(self, torque_limit: float) -> int:
        """The largest torque in ‰ whose output-axis torque stays within ``torque_limit``.

        Rounded down, so that eq. 30 holds for the torque the drive is actually sent: the
        host quantises its commands to at most this many ‰, and writes it to max torque
        0x6072, so the drive's own limit and the host's are the same value.

        :param torque_limit: output-axis torque limit, N·m, > 0.
        :returns: ‰ of the rated motor torque, saturated to 0…65535.
        :raises UnitError: when ``torque_limit`` is not finite and > 0.
        """
        if not (math.isfinite(torque_limit) and torque_limit > 0.0):
            raise UnitError(f"torque limit must be finite and > 0, got {torque_limit}")
        permille = math.floor(torque_limit * abs(self._permille_per_Nm) + 1e-9)
        return min(permille, _UINT16_MAX)
