"""Constant-memory timing statistics against numpy on the same samples."""

from __future__ import annotations

import random

import numpy as np
import pytest

from psmc_hil.timing import LoopTiming, TimingStat


def test_percentiles_and_moments_match_numpy_within_one_bin() -> None:
    rng = random.Random(1)
    samples = [int(rng.lognormvariate(10, 1.2)) for _ in range(20_000)]
    stat = TimingStat()
    for s in samples:
        stat.add(s)
    summary = stat.summary()
    arr = np.array(samples, dtype=float)
    ordered = sorted(samples)
    assert summary.count == len(samples)
    assert summary.mean == pytest.approx(arr.mean(), rel=1e-9)
    assert summary.std == pytest.approx(arr.std(ddof=1), rel=1e-9)
    assert summary.min == min(samples) and summary.max == max(samples)
    for ppm, got in ((500_000, summary.p50), (990_000, summary.p99), (999_000, summary.p999)):
        exact = ordered[-(-ppm * len(samples) // 1_000_000) - 1]  # the inverted-CDF order statistic
        bin_ns = 1_000 if exact < 10_000_000 else 1_000_000
        assert exact <= got <= exact + bin_ns


def test_memory_does_not_grow_with_samples() -> None:
    stat = TimingStat()
    size = len(stat._bins)
    for i in range(50_000):
        stat.add(i * 997)
    assert len(stat._bins) == size


def test_overflow_and_negative_samples() -> None:
    stat = TimingStat()
    stat.add(-5)
    stat.add(5_000_000_000)
    s = stat.summary()
    assert s.min == 0 and s.max == 5_000_000_000
    assert s.p999 == 5_000_000_000


def test_empty_summary_and_describe() -> None:
    timing = LoopTiming()
    assert timing.summaries()["loop.lateness"].count == 0
    assert timing.lateness.summary().describe() == "no samples"
    timing.lateness.add(12_000)
    assert "p50 ≤ 12 us" in timing.lateness.summary().describe()
