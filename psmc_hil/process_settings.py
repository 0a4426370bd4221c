"""Interpreter-wide settings a run changes while its loop runs, shared by concurrent runs.

The garbage collector (``gc.disable``/``gc.freeze``) and the GIL switch interval
(``sys.setswitchinterval``) belong to the process, not to a run. Two runs in two threads
(``psmc_hil.run`` from a thread pool, a notebook) must not undo each other's setting: the
first run to enter changes it, the last one to leave restores it (a count under a lock).
"""

from __future__ import annotations

import contextlib
import gc
import sys
import threading
from collections.abc import Iterator

_LOCK = threading.Lock()
_gc_users = 0
_switch_users = 0
_switch_previous = 0.0


@contextlib.contextmanager
def no_gc() -> Iterator[None]:
    """No collector pause while the drives are enabled: collect and freeze what set-up built,
    collect again afterwards (when the last concurrent run leaves)."""
    global _gc_users
    with _LOCK:
        if _gc_users == 0:
            gc.collect()
            gc.freeze()
            gc.disable()
        _gc_users += 1
    try:
        yield
    finally:
        with _LOCK:
            _gc_users -= 1
            last = _gc_users == 0
            if last:
                gc.enable()
                gc.unfreeze()
        if last:
            gc.collect()


@contextlib.contextmanager
def switch_interval(seconds: float) -> Iterator[None]:
    """``sys.setswitchinterval(seconds)`` while any run is inside (the smallest asked for
    wins); the interpreter's previous interval when the last one leaves."""
    global _switch_users, _switch_previous
    with _LOCK:
        if _switch_users == 0:
            _switch_previous = sys.getswitchinterval()
        _switch_users += 1
        sys.setswitchinterval(min(seconds, sys.getswitchinterval()))
    try:
        yield
    finally:
        with _LOCK:
            _switch_users -= 1
            if _switch_users == 0:
                sys.setswitchinterval(_switch_previous)
