"""The simulated drive's coupling to its joint of the plant: samples in CAN units, torque out in SI.

Units inside the drive are CAN units: position in encoder increments (motor side), velocity in
increments/s, torque in ‰ of the motor rated torque 0x6076 (mN·m). The plant works in SI at the
output axis, joint frame. With ``k = gear · counts_per_rev / 2π``:

- position actual 0x6064 = ``round(sign · (q − offset) · k)`` wrapped to int32, the exact
  inverse of the host's ``q = sign · inc / k + offset``;
- velocity actual 0x606C = ``round(sign · q̇ · k)``;
- torque actual 0x6077 = ``round(1000 · sign · τ_applied / (rated · gear · η))``;
- output torque = ``sign · ‰/1000 · rated · gear · η``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Protocol

from virtual_bus.errors import VirtualBusOperationError
from virtual_bus.spec import DriveSpec

_INT32 = 1 << 32


class JointPlant(Protocol):
    """The part of the plant one drive acts on (see :mod:`virtual_bus.plant`)."""

    def advance_to(self, t_ns: int) -> None:
        """Integrate up to ``t_ns``."""

    def joint_position(self, i: int) -> float:
        """Output-axis angle of joint ``i``, rad."""

    def joint_velocity(self, i: int) -> float:
        """Output-axis velocity of joint ``i``, rad/s."""

    def set_joint_torque(self, i: int, tau: float) -> None:
        """Commanded output-axis torque of joint ``i``, N·m."""

    def applied_torque(self, i: int) -> float:
        """Torque the actuator of joint ``i`` applies now (after the rise delay), N·m."""


class PlantCoupling:
    """Joint ``spec.joint`` of the plant, as one drive senses and drives it. RT-safe.

    :param spec: the drive's encoder, gear, sign, offset and efficiency.
    :param plant: the mechanics.
    :param on_blocked: called with the error each time advancing the plant fails (the
        mechanism broke); the drive faults with 0x7121 (motor blocked).
    """

    def __init__(
        self,
        spec: DriveSpec,
        plant: JointPlant,
        on_blocked: Callable[[VirtualBusOperationError], None],
    ) -> None:
        self._spec = spec
        self._plant = plant
        self._joint = spec.joint
        self._on_blocked = on_blocked
        self._k = spec.gear_ratio * spec.counts_per_rev / (2.0 * math.pi)
        self._time_ns = -1
        self._full_scale_mnm = 1.0  # 0x6076 at the output axis, mN·m: 1000 ‰ of torque actual
        self._nm_per_permille = 0.0  # output-axis N·m (joint frame) per ‰ of target torque

    def set_rated_torque(self, mnm: int) -> None:
        """Scale the torques by the motor rated torque 0x6076, mN·m."""
        spec = self._spec
        self._full_scale_mnm = mnm * spec.gear_ratio * spec.efficiency
        self._nm_per_permille = spec.sign * mnm * spec.gear_ratio * spec.efficiency / 1e6

    def advance(self, t_ns: int) -> None:
        """Move the plant to ``t_ns``; a mechanism that broke (PlantError) blocks the motor."""
        self._time_ns = t_ns
        try:
            self._plant.advance_to(t_ns)
        except VirtualBusOperationError as exc:
            self._on_blocked(exc)

    def sample(self, t_ns: int, glitch: int) -> tuple[int, int, int]:
        """The plant at ``t_ns`` in CAN units.

        :param t_ns: the sample time (the plant is advanced to it).
        :param glitch: increments added to the position (an injected encoder glitch).
        :returns: (position actual 0x6064, velocity actual 0x606C, torque actual 0x6077).
        """
        plant = self._plant
        self.advance(t_ns)
        spec = self._spec
        j = self._joint
        sign = spec.sign
        counts = round(sign * (plant.joint_position(j) - spec.offset) * self._k) + glitch
        velocity = _wrap_int32(round(sign * plant.joint_velocity(j) * self._k))
        permille = round(1_000_000.0 * sign * plant.applied_torque(j) / self._full_scale_mnm)
        return _wrap_int32(counts), velocity, max(-32768, min(32767, permille))

    def command(self, permille: int, now_ns: int | None) -> None:
        """Apply ``permille`` of the rated torque from ``now_ns`` on (``None``: not started).

        A torque changed between SYNCs acts from now on: the plant is advanced to now first.
        """
        if now_ns is not None and now_ns != self._time_ns:
            self.advance(now_ns)
        self._plant.set_joint_torque(self._joint, permille * self._nm_per_permille)


def _wrap_int32(value: int) -> int:
    """Two's-complement wraparound of an encoder counter to int32."""
    return (value + (1 << 31)) % _INT32 - (1 << 31)
