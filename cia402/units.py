"""The two unit factors of a CiA 402 joint at the output axis (``drivers.cia402.units``).

Position: 0x6064 counts motor encoder increments; the joint angle is
``q = n · rad_per_count + offset`` with ``rad_per_count = sign · 2π / (counts_per_rev ·
gear_ratio)``. Torque: 0x6071 / 0x6077 are ‰ of the rated motor torque 0x6076 (mN·m); an
output-axis torque τ is ``τ · permille_per_nm`` ‰ with ``permille_per_nm = sign · 10⁶ /
(gear_ratio · efficiency · rated_mNm)``. The host driver and the log's replay both take their
factors from here, computed in this order, so their values agree to the last bit.
"""

from __future__ import annotations

import math


def rad_per_count(counts_per_rev: float, gear_ratio: float, sign: int) -> float:
    """Output-axis angle of one encoder increment, rad, sign included."""
    return sign * 2.0 * math.pi / (counts_per_rev * gear_ratio)


def permille_per_nm(
    gear_ratio: float, efficiency: float, rated_torque_mNm: float, sign: int
) -> float:
    """‰ of the rated motor torque per N·m at the output axis, sign included."""
    return sign * 1e6 / (gear_ratio * efficiency * rated_torque_mNm)
