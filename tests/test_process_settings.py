"""Interpreter-wide settings of the loop, shared by overlapping runs: the last one out restores."""

from __future__ import annotations

import gc
import sys

from psmc_hil.process_settings import no_gc, switch_interval


def test_the_collector_stays_off_until_the_last_run_leaves() -> None:
    assert gc.isenabled()
    first, second = no_gc(), no_gc()
    first.__enter__()
    second.__enter__()
    first.__exit__(None, None, None)  # runs overlap: the first one ends while the second runs
    assert not gc.isenabled()
    assert gc.get_freeze_count() > 0
    second.__exit__(None, None, None)
    assert gc.isenabled()
    assert gc.get_freeze_count() == 0


def test_the_switch_interval_comes_back_when_the_last_run_leaves() -> None:
    before = sys.getswitchinterval()
    first, second = switch_interval(2e-4), switch_interval(2e-4)
    first.__enter__()
    second.__enter__()
    first.__exit__(None, None, None)
    assert sys.getswitchinterval() < 1e-3  # still the loop's (the default is 5 ms)
    second.__exit__(None, None, None)
    assert sys.getswitchinterval() == before
