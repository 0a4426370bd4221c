"""A lockstep clock paced to the wall clock, so a live viewer sees the run as it would happen.

Simulated time advances at ``factor`` × wall time at most: each sleep first advances the
simulation (exactly as :class:`psmc_hil.clock.SimulatedClock` does, so the message data do not
change), then waits until the wall clock has caught up. A simulation slower than the pace is
not made up for in a burst later: the pacing restarts from where it is.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from psmc_hil.clock import Clock

#: Wall-clock lag of the simulation after which the pacing restarts from now, ns.
_RESTART_AFTER_NS = 100_000_000


class PacedClock:
    """Wraps a simulated clock; ``kind`` stays ``"simulated"``.

    :param inner: the lockstep clock.
    :param factor: simulated seconds per wall-clock second (> 0).
    :param wall_ns: the wall clock (monotonic), ns. :param sleep: sleeps seconds.
    """

    def __init__(
        self,
        inner: Clock,
        factor: float,
        wall_ns: Callable[[], int] = time.monotonic_ns,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.kind = inner.kind
        self._inner = inner
        self._factor = factor
        self._wall_ns = wall_ns
        self._sleep = sleep
        self._anchor: tuple[int, int] | None = None  # (simulated, wall) at the pacing's start

    def now_ns(self) -> int:
        """The simulated time, ns."""
        return self._inner.now_ns()

    def sleep_until(self, deadline_ns: int) -> int:
        """Advance the simulation to ``deadline_ns``, then wait for the wall clock."""
        woke = self._inner.sleep_until(deadline_ns)
        wall = self._wall_ns()
        if self._anchor is None:
            self._anchor = (woke, wall)
            return woke
        sim0, wall0 = self._anchor
        due = wall0 + round((woke - sim0) / self._factor)
        if due > wall:
            self._sleep((due - wall) / 1e9)
        elif wall - due > _RESTART_AFTER_NS:
            self._anchor = (woke, wall)
        return woke
