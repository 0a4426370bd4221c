"""The loop's two clocks behind one interface: real time and simulated (lockstep) time.

The loop is the only place that knows time (DESIGN.md). It asks a :class:`Clock` for "now" once
per cycle and sleeps to absolute deadlines; overruns are counted by the loop and skipped, never
caught up in a burst (STYLE.md habit 5).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Final, Protocol

#: A spinning :class:`RealTimeClock` stops calling ``while_spinning`` this long before the
#: deadline, ns, so that a poll that finds a frame does not make the wake-up late.
POLL_GUARD_NS: Final = 20_000


class Clock(Protocol):
    """What the loop needs of a clock. All times are integer nanoseconds."""

    #: ``"realtime"`` or ``"simulated"``; written to the MCAP ``psmc_hil.run`` metadata.
    kind: str

    def now_ns(self) -> int:
        """The current time of this clock, ns. RT-safe."""
        ...

    def sleep_until(self, deadline_ns: int) -> int:
        """Return at (or as soon as possible after) ``deadline_ns``; returns the wake-up, ns."""
        ...


class SimulatedMedium(Protocol):
    """The part of ``virtual_bus.medium.Medium`` that a simulated clock drives."""

    def now_ns(self) -> int: ...

    def advance_to(self, t_ns: int) -> None: ...


class SimulatedClock:
    """Lockstep time: sleeping advances the in-process virtual bus (and everything on it).

    Deterministic and as fast as the simulation runs; a wake-up is never late.
    """

    kind = "simulated"

    def __init__(self, medium: SimulatedMedium) -> None:
        self._medium = medium

    def now_ns(self) -> int:
        """Simulated time of the medium, ns."""
        return self._medium.now_ns()

    def sleep_until(self, deadline_ns: int) -> int:
        """Advance the medium to ``deadline_ns`` (no-op when already past it)."""
        if deadline_ns > self._medium.now_ns():
            self._medium.advance_to(deadline_ns)
        return self._medium.now_ns()


def sleep_plan(now_ns: int, deadline_ns: int, margin_ns: int) -> int:
    """How long to sleep in the OS before spinning to the deadline, ns (0: do not sleep).

    The OS sleep overshoots by a scheduler-dependent amount, so the loop sleeps to
    ``deadline − margin`` and spins the rest.
    """
    return max(0, deadline_ns - margin_ns - now_ns)


class RealTimeClock:
    """Wall-clock time on ``CLOCK_MONOTONIC`` with absolute deadlines.

    :param margin_ns: sleep ends this long before the deadline; the rest is spun (if ``spin``).
    :param spin: busy-wait the final ``margin_ns``; without it the OS sleep goes to the deadline.
    """

    kind = "realtime"

    def __init__(self, margin_ns: int = 200_000, spin: bool = True) -> None:
        if margin_ns < 0:
            raise ValueError(f"margin_ns must be >= 0, got {margin_ns}")
        self._margin_ns = margin_ns if spin else 0
        self._spin = spin
        #: Called over and over while spinning to a deadline, until :data:`POLL_GUARD_NS`
        #: before it (the loop reads the bus there: what comes in is handled before the
        #: deadline, and its receive path is warm when the cycle starts). Must be quick.
        self.while_spinning: Callable[[], None] | None = None

    def now_ns(self) -> int:
        """Monotonic time, ns. RT-safe."""
        return time.monotonic_ns()

    def sleep_until(self, deadline_ns: int) -> int:
        """Sleep to ``deadline_ns − margin``, then spin to the deadline; returns the wake-up."""
        now = time.monotonic_ns()
        pause = sleep_plan(now, deadline_ns, self._margin_ns)
        if pause:
            time.sleep(pause / 1e9)
            now = time.monotonic_ns()
        if self._spin:
            poll = self.while_spinning
            if poll is not None:
                while now < deadline_ns - POLL_GUARD_NS:
                    poll()
                    now = time.monotonic_ns()
            while now < deadline_ns:
                now = time.monotonic_ns()
        return now
