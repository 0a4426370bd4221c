"""Which phase a frame belongs to (psmc_hil.frame_reader): lockstep hold, real time pass-through.

The bus here is a script of (frame, end time): reading a frame moves the clock to its end, as
a lockstep medium does (the whole path runs in tests/test_lockstep_digests.py).
"""

from __future__ import annotations

import can

from psmc_hil.frame_reader import BusFrames, LockstepFrames


class ScriptedBus:
    """``recv`` returns the next scripted frame and moves :attr:`now` to its end."""

    kind = "simulated"

    def __init__(self, frames: list[tuple[int, int]]) -> None:
        self.frames = [(can.Message(arbitration_id=i), end) for i, end in frames]
        self.now = 0

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if not self.frames:
            return None
        msg, end = self.frames.pop(0)
        self.now = max(self.now, end)
        return msg

    def now_ns(self) -> int:
        return self.now

    def sleep_until(self, deadline_ns: int) -> int:
        self.now = max(self.now, deadline_ns)
        return self.now


def test_lockstep_holds_a_frame_that_ends_after_the_phase_for_the_next_one() -> None:
    bus = ScriptedBus([(1, 100), (2, 250), (3, 260)])
    frames = LockstepFrames(bus, bus)  # type: ignore[arg-type]
    first = frames.recv(0.0, 200)
    assert first is not None and first.arbitration_id == 1
    assert frames.recv(0.0, 200) is None  # ends at 250: after the limit, held
    assert frames.blocked
    assert frames.take_held(240) is None  # still not this phase's
    assert frames.blocked
    held = frames.take_held(250)
    assert held is not None and held.arbitration_id == 2
    assert not frames.blocked
    third = frames.recv(0.0, 300)
    assert third is not None and third.arbitration_id == 3
    assert frames.leftover() is None


def test_lockstep_hands_back_a_frame_still_held_at_the_end_with_its_end_time() -> None:
    bus = ScriptedBus([(7, 500)])
    frames = LockstepFrames(bus, bus)  # type: ignore[arg-type]
    assert frames.recv(0.0, 100) is None
    leftover = frames.leftover()
    assert leftover is not None
    assert (leftover[0].arbitration_id, leftover[1]) == (7, 500)
    assert not frames.blocked and frames.leftover() is None


def test_real_time_never_holds() -> None:
    bus = ScriptedBus([(1, 10_000)])
    frames = BusFrames(bus)  # type: ignore[arg-type]
    msg = frames.recv(0.0, 0)
    assert msg is not None and msg.arbitration_id == 1
    assert not frames.blocked
    assert frames.take_held(10**12) is None
    assert frames.leftover() is None
