"""Timer-driven services of a simulated drive: the heartbeat producer and the link watchdog.

Both run on the port's timers (``schedule(t_ns, callback)``), so in lockstep they act on
simulated time and in the same order on every run; on the wall clock (``BusPort``) the same
code runs on its timer thread. Neither holds a lock: the port serialises the callbacks.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

from cia402.emcy import EmcyCode
from cia402.objects import COB_HEARTBEAT, consumer_heartbeat_fields


class Clock(Protocol):
    """The part of a port the timers use."""

    def now_ns(self) -> int:
        """The port's clock, ns."""

    def schedule(self, t_ns: int, callback: Callable[[], None]) -> Any:
        """Run ``callback()`` at ``t_ns``; returns a handle with ``cancel()``."""


class HeartbeatProducer:
    """CiA 301 heartbeat producer (0x1017): ``beat()`` every period, first one a period away.

    :param beat: sends one heartbeat frame (the drive knows its NMT state).
    """

    def __init__(self, beat: Callable[[], None]) -> None:
        self._beat = beat
        self._clock: Clock | None = None
        self._timer: Any = None
        self._period_ns = 0
        self._due_ns = 0

    def restart(self, clock: Clock | None, period_ms: int) -> None:
        """(Re)start with ``period_ms`` (0 stops it) from now.

        :param clock: the drive's port; ``None`` before the drive is started (no beat).
        :param period_ms: producer heartbeat time, ms.
        """
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        self._clock = clock
        self._period_ns = period_ms * 1_000_000
        if period_ms > 0 and clock is not None:
            self._due_ns = clock.now_ns() + self._period_ns
            self._timer = clock.schedule(self._due_ns, self._fire)

    def _fire(self) -> None:
        clock = self._clock
        if clock is None:
            return
        self._beat()
        # Next beat from the due time, not from "now": no drift on a late wall-clock timer.
        self._due_ns += self._period_ns
        self._timer = clock.schedule(self._due_ns, self._fire)


class LinkWatchdog:
    """SYNC and command (RPDO) monitoring while the drive is in *operation enabled*.

    Each monitor is armed by the drive once *operation enabled* has seen a SYNC (an RPDO), and
    disarmed when the drive leaves that state; a gap of at least the timeout between the last
    one seen and now trips it. One timer at a time, at the earliest deadline.

    :param sync_timeout_ns: SYNC gap that trips, ns (0 = off).
    :param command_timeout_ns: RPDO gap that trips, ns (0 = off).
    :param on_trip: called with :attr:`~cia402.emcy.EmcyCode.HEARTBEAT_ERROR` (SYNC: CiA 301
        has no code of its own for a lost SYNC; the drive reports it as the life guard /
        heartbeat error 0x8130) or :attr:`~cia402.emcy.EmcyCode.RPDO_TIMEOUT`.
    """

    def __init__(
        self, sync_timeout_ns: int, command_timeout_ns: int, on_trip: Callable[[EmcyCode], None]
    ) -> None:
        self._sync_timeout = sync_timeout_ns
        self._command_timeout = command_timeout_ns
        self._on_trip = on_trip
        self._clock: Clock | None = None
        self._timer: Any = None
        self._sync_armed = False
        self._rpdo_armed = False
        self.last_sync_ns = 0
        self.last_rpdo_ns = 0

    def arm(self, clock: Clock, *, sync: bool, rpdo: bool) -> None:
        """Start monitoring SYNC and/or RPDO (no-op for one already running). RT-safe."""
        self._clock = clock
        self._sync_armed |= sync
        self._rpdo_armed |= rpdo
        if self._timer is None and (self._sync_armed or self._rpdo_armed):
            self._schedule()

    def disarm(self) -> None:
        """Stop monitoring (the drive left *operation enabled*); a pending timer finds nothing."""
        self._sync_armed = False
        self._rpdo_armed = False

    def reset(self) -> None:
        """Power-on: disarmed, no timer, nothing seen."""
        self.disarm()
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        self.last_sync_ns = 0
        self.last_rpdo_ns = 0

    def _schedule(self) -> None:
        deadlines = []
        if self._sync_armed and self._sync_timeout:
            deadlines.append(self.last_sync_ns + self._sync_timeout)
        if self._rpdo_armed and self._command_timeout:
            deadlines.append(self.last_rpdo_ns + self._command_timeout)
        clock = self._clock
        self._timer = (
            clock.schedule(min(deadlines), self._check) if deadlines and clock is not None else None
        )

    def _check(self) -> None:
        self._timer = None
        clock = self._clock
        if clock is None:
            return
        now = clock.now_ns()
        for armed, timeout, last, code in (
            (self._sync_armed, self._sync_timeout, self.last_sync_ns, EmcyCode.HEARTBEAT_ERROR),
            (self._rpdo_armed, self._command_timeout, self.last_rpdo_ns, EmcyCode.RPDO_TIMEOUT),
        ):
            if armed and timeout and now - last >= timeout:
                self.disarm()
                self._on_trip(code)
                return
        self._schedule()


class HeartbeatConsumer:
    """CiA 301 heartbeat consumer (0x1016, one entry): watches one producer's heartbeat.

    Configured by an entry ``node << 16 | time_ms`` (node 0 or time 0: off). Monitoring starts
    with the first heartbeat received after configuration; a gap of ``time_ms`` since the last
    one is a heartbeat event (``on_timeout()``, once), after which monitoring waits for the
    next heartbeat again.

    :param on_timeout: the drive's reaction (EMCY 0x8130, then 0x6007).
    """

    def __init__(self, on_timeout: Callable[[], None]) -> None:
        self._on_timeout = on_timeout
        self._clock: Clock | None = None
        self._timer: Any = None
        self.node = 0
        self._timeout_ns = 0
        self._last_ns = 0
        self._watching = False

    @property
    def cob_id(self) -> int:
        """COB-ID of the watched heartbeat, or -1 when off."""
        return COB_HEARTBEAT + self.node if self.node and self._timeout_ns else -1

    def configure(self, clock: Clock | None, entry: int) -> None:
        """(Re)configure from a 0x1016 entry; monitoring restarts with the next heartbeat."""
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        self._clock = clock
        self.node, time_ms = consumer_heartbeat_fields(entry)
        self._timeout_ns = time_ms * 1_000_000
        self._watching = False

    def beat(self) -> None:
        """A heartbeat of the watched node arrived (port callback)."""
        clock = self._clock
        if clock is None or not self._timeout_ns:
            return
        self._last_ns = clock.now_ns()
        self._watching = True
        if self._timer is None:
            self._timer = clock.schedule(self._last_ns + self._timeout_ns, self._check)

    def _check(self) -> None:
        self._timer = None
        clock = self._clock
        if clock is None or not self._watching:
            return
        due = self._last_ns + self._timeout_ns
        if clock.now_ns() >= due:
            self._watching = False
            self._on_timeout()
        else:
            self._timer = clock.schedule(due, self._check)
