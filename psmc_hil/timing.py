"""Timing statistics in constant memory (STYLE.md habit 6).

Each quantity (wake-up lateness, compute time, feedback arrival) keeps Welford's running mean and
variance, min, max and a fixed histogram from which p50/p99/p99.9 are read. Memory does not grow
with the number of cycles; NaN samples cannot occur (samples are integer ns).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: Histogram resolution: 1 µs bins up to 10 ms, then 1 ms bins up to 1 s, then one overflow bin.
_FINE_NS = 1_000
_FINE_BINS = 10_000
_COARSE_NS = 1_000_000
_COARSE_BINS = 990
_FINE_LIMIT = _FINE_NS * _FINE_BINS


@dataclass(frozen=True, slots=True)
class Summary:
    """Figures of one statistic, ns (percentiles are bin upper edges: ≤ 1 µs error below 10 ms)."""

    count: int
    mean: float
    std: float
    min: int
    max: int
    p50: int
    p99: int
    p999: int

    def describe(self, unit: str = "us") -> str:
        """One line, e.g. ``p50 ≤ 12 us  p99 ≤ 40 us  p99.9 ≤ 81 us  max 130 us  (n=9000)``.

        The percentiles are bin upper edges, so upper bounds (``≤``); ``max`` is exact. The
        exact percentiles of a run are those of its log (``psmc-hil replay``).
        """
        scale = {"us": 1e3, "ms": 1e6}[unit]
        if self.count == 0:
            return "no samples"
        return (
            f"p50 ≤ {self.p50 / scale:.0f} {unit}  p99 ≤ {self.p99 / scale:.0f} {unit}  "
            f"p99.9 ≤ {self.p999 / scale:.0f} {unit}  max {self.max / scale:.0f} {unit}  "
            f"(n={self.count})"
        )


class TimingStat:
    """One timing quantity; ``add`` is RT-safe (no allocation, O(1))."""

    __slots__ = ("_bins", "_count", "_m2", "_max", "_mean", "_min")

    def __init__(self) -> None:
        self._bins = [0] * (_FINE_BINS + _COARSE_BINS + 1)
        self._count = 0
        self._mean = 0.0
        self._m2 = 0.0
        self._min = 0
        self._max = 0

    def add(self, sample_ns: int) -> None:
        """Record one sample (negative values count as 0: early is on time)."""
        x = sample_ns if sample_ns > 0 else 0
        n = self._count + 1
        self._count = n
        delta = x - self._mean
        self._mean += delta / n
        self._m2 += delta * (x - self._mean)
        if n == 1 or x < self._min:
            self._min = x
        if x > self._max:
            self._max = x
        if x < _FINE_LIMIT:
            self._bins[x // _FINE_NS] += 1
        else:
            i = _FINE_BINS + (x - _FINE_LIMIT) // _COARSE_NS
            self._bins[i if i < len(self._bins) else len(self._bins) - 1] += 1

    @property
    def count(self) -> int:
        """Number of samples."""
        return self._count

    def _percentile(self, ppm: int) -> int:
        # Integer arithmetic: ceil(q·n) in floats is off by one when q·n is an integer.
        target = max(1, (ppm * self._count + 999_999) // 1_000_000)
        seen = 0
        last = len(self._bins) - 1
        for i, c in enumerate(self._bins):
            seen += c
            if seen >= target:
                if i == last:
                    return self._max
                if i < _FINE_BINS:
                    edge = (i + 1) * _FINE_NS
                else:
                    edge = _FINE_LIMIT + (i - _FINE_BINS + 1) * _COARSE_NS
                return min(edge, self._max)
        return self._max

    def summary(self) -> Summary:
        """The figures so far (not RT-safe: walks the histogram)."""
        if self._count == 0:
            return Summary(0, 0.0, 0.0, 0, 0, 0, 0, 0)
        std = math.sqrt(self._m2 / (self._count - 1)) if self._count > 1 else 0.0
        return Summary(
            self._count,
            self._mean,
            std,
            self._min,
            self._max,
            self._percentile(500_000),
            self._percentile(990_000),
            self._percentile(999_000),
        )


class LoopTiming:
    """The loop's timing figures under stable dotted names (``loop.lateness`` …)."""

    __slots__ = ("compute", "feedback", "lateness", "missed_deadlines")

    def __init__(self) -> None:
        self.lateness = TimingStat()
        self.compute = TimingStat()
        self.feedback = TimingStat()
        self.missed_deadlines = 0

    def summaries(self) -> dict[str, Summary]:
        """``{"loop.lateness": …, "loop.compute": …, "loop.feedback": …}``."""
        return {
            "loop.lateness": self.lateness.summary(),
            "loop.compute": self.compute.summary(),
            "loop.feedback": self.feedback.summary(),
        }
