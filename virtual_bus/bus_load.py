"""Bus-load statistics of one CAN segment per second of medium time, in constant memory."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Final

NS_PER_S: Final = 1_000_000_000


@dataclass(frozen=True)
class SecondLoad:
    """Bus activity in one second of medium time.

    :param second: index of the second since the medium started.
    :param busy_ns: ns the bus was occupied in that second.
    :param frames: frames (data, remote and error) that ended in that second.
    :param error_frames: error frames among them.
    """

    second: int
    busy_ns: int
    frames: int
    error_frames: int

    @property
    def busy_fraction(self) -> float:
        """Fraction of the second the bus was occupied, 0..1."""
        return self.busy_ns / NS_PER_S


@dataclass(frozen=True)
class LoadReport:
    """Bus-load statistics: recent seconds (bounded history) plus totals since start.

    :param seconds: the kept seconds, oldest first; the last one may still be in progress.
    :param elapsed_ns: medium time since start, ns.
    :param busy_ns: total bus-occupied time, ns.
    :param frames: total frames on the wire.
    :param error_frames: total error frames.
    :param lost_frames: frames that never made it (dropped, bus-off).
    """

    seconds: tuple[SecondLoad, ...]
    elapsed_ns: int
    busy_ns: int
    frames: int
    error_frames: int
    lost_frames: int

    @property
    def busy_fraction(self) -> float:
        """Mean bus load since start, 0..1 (0 before any time elapsed)."""
        return self.busy_ns / self.elapsed_ns if self.elapsed_ns > 0 else 0.0

    @property
    def peak_busy_fraction(self) -> float:
        """Highest per-second load among the kept seconds, 0..1."""
        return max((s.busy_fraction for s in self.seconds), default=0.0)


class LoadMeter:
    """Per-second bus-load accounting in O(1) memory per kept second.

    :param origin_ns: medium time of second 0.
    :param history_seconds: how many seconds the ring keeps.
    """

    def __init__(self, origin_ns: int, history_seconds: int) -> None:
        self._origin = origin_ns
        self._ring: deque[list[int]] = deque(maxlen=history_seconds)
        self._ring.append([0, 0, 0, 0])  # [second, busy_ns, frames, error_frames]
        self.busy_ns = 0
        self.frames = 0
        self.error_frames = 0
        self.lost_frames = 0

    def _entry(self, second: int) -> list[int] | None:
        ring = self._ring
        current = ring[-1][0]
        if second > current:
            gap = min(second - current, ring.maxlen or 1)
            for s in range(second - gap + 1, second + 1):
                ring.append([s, 0, 0, 0])
            return ring[-1]
        back = current - second
        return ring[-1 - back] if back < len(ring) else None

    def add_frame(self, start_ns: int, end_ns: int, is_error: bool) -> None:
        """Account one frame that occupied the bus over ``[start_ns, end_ns)``."""
        rel, rel_end = start_ns - self._origin, end_ns - self._origin
        self.busy_ns += rel_end - rel
        self.frames += 1
        entry = self._ring[-1]
        base = entry[0] * NS_PER_S
        if not is_error and base <= rel and rel_end <= base + NS_PER_S:  # the common case
            entry[1] += rel_end - rel
            entry[2] += 1
            return
        while rel < rel_end:
            second = rel // NS_PER_S
            seg_end = min(rel_end, (second + 1) * NS_PER_S)
            seg = self._entry(second)
            if seg is not None:
                seg[1] += seg_end - rel
            rel = seg_end
        last = self._entry((rel_end - 1) // NS_PER_S)
        if last is not None:
            last[2] += 1
        if is_error:
            self.error_frames += 1
            if last is not None:
                last[3] += 1

    def report(self, now_ns: int) -> LoadReport:
        """A snapshot; seconds without traffic up to ``now_ns`` appear as zeros."""
        elapsed = max(0, now_ns - self._origin)
        self._entry(max(0, elapsed - 1) // NS_PER_S)
        return LoadReport(
            seconds=tuple(SecondLoad(*e) for e in self._ring),
            elapsed_ns=elapsed,
            busy_ns=self.busy_ns,
            frames=self.frames,
            error_frames=self.error_frames,
            lost_frames=self.lost_frames,
        )
