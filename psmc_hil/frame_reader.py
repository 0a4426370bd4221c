"""How the loop receives frames: straight from the bus, or held to their phase in lockstep.

The loop reads in two phases per cycle, each with a time limit: the drain (frames that arrived
since the last cycle, limit: the wake-up) and the feedback wait (limit: the feedback
deadline). In real time a frame that a receive returns has arrived (:class:`BusFrames`). In
lockstep reading a frame moves the simulated clock to its end, so a receive can return a frame
that ends after the phase's limit; :class:`LockstepFrames` holds such a frame, with its end,
for the phase it belongs to, as on a bus it would not have arrived yet. The gateway picks the
reader for its clock; the loop has no lockstep branch.
"""

from __future__ import annotations

from typing import Protocol

import can

from psmc_hil.clock import Clock


class FrameReader(Protocol):
    """What the loop receives through (:class:`BusFrames`, :class:`LockstepFrames`)."""

    @property
    def blocked(self) -> bool:
        """A frame is held for a later phase: the current phase reads nothing more."""
        ...

    def take_held(self, limit_ns: int) -> can.Message | None:
        """The held frame if it ends by ``limit_ns`` (it is no longer held then), else None."""
        ...

    def recv(self, timeout_s: float, limit_ns: int) -> can.Message | None:
        """The next frame of this phase, or None (none within ``timeout_s``, or held).

        :raises can.CanError: from the bus.
        """
        ...

    def waiting(self) -> can.Message | None:
        """A frame that has already arrived, read without waiting, or None.

        :raises can.CanError: from the bus.
        """
        ...

    def leftover(self) -> tuple[can.Message, int] | None:
        """The frame still held when the loop ends, with its end time, ns (it is released)."""
        ...


class BusFrames:
    """Real time: every frame a receive returns belongs to the phase that reads it."""

    __slots__ = ("_bus",)

    def __init__(self, bus: can.BusABC) -> None:
        self._bus = bus

    @property
    def blocked(self) -> bool:
        return False

    def take_held(self, limit_ns: int) -> can.Message | None:
        return None

    def recv(self, timeout_s: float, limit_ns: int) -> can.Message | None:
        return self._bus.recv(timeout_s)

    def waiting(self) -> can.Message | None:
        return self._bus.recv(0.0)

    def leftover(self) -> tuple[can.Message, int] | None:
        return None


class LockstepFrames:
    """Lockstep: a frame that ends after the phase's limit is held for the next phase."""

    __slots__ = ("_bus", "_clock", "_held", "_held_ns")

    def __init__(self, bus: can.BusABC, clock: Clock) -> None:
        self._bus = bus
        self._clock = clock
        self._held: can.Message | None = None
        self._held_ns = 0

    @property
    def blocked(self) -> bool:
        return self._held is not None

    def take_held(self, limit_ns: int) -> can.Message | None:
        held = self._held
        if held is None or self._held_ns > limit_ns:
            return None
        self._held = None
        return held

    def recv(self, timeout_s: float, limit_ns: int) -> can.Message | None:
        msg = self._bus.recv(timeout_s)
        if msg is None:
            return None
        end = self._clock.now_ns()
        if end <= limit_ns:
            return msg
        self._held = msg
        self._held_ns = end
        return None

    def waiting(self) -> can.Message | None:
        """None: reading moves the simulated clock to a frame's end, in the order frames end,
        so every frame that has arrived by now has been read."""
        return None

    def leftover(self) -> tuple[can.Message, int] | None:
        held = self._held
        if held is None:
            return None
        self._held = None
        return held, self._held_ns
