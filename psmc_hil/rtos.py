"""Optional real-time settings of the loop process: SCHED_FIFO, mlockall, CPU affinity.

Each helper returns ``(ok, message)`` instead of raising (as realtime_tools does): a setting that
is not permitted is reported with a clear message and the loop runs without it.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
from collections.abc import Callable

_MCL_CURRENT = 1
_MCL_FUTURE = 2
_PR_SET_TIMERSLACK = 29
_PR_GET_TIMERSLACK = 30


def set_fifo_priority(priority: int) -> tuple[bool, str]:
    """Run this process under ``SCHED_FIFO`` at ``priority`` (1..99)."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        return False, (
            f"SCHED_FIFO priority {priority} not permitted (needs root or CAP_SYS_NICE / "
            "an rtprio limit in /etc/security/limits.conf); running with normal scheduling"
        )
    except (OSError, AttributeError) as exc:
        return False, f"SCHED_FIFO priority {priority} not available: {exc}"
    return True, f"SCHED_FIFO priority {priority}"


def lock_memory() -> tuple[bool, str]:
    """``mlockall(MCL_CURRENT | MCL_FUTURE)``: no page faults in the loop."""
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name, use_errno=True)
        rc = libc.mlockall(_MCL_CURRENT | _MCL_FUTURE)
    except (OSError, AttributeError) as exc:
        return False, f"mlockall not available: {exc}"
    if rc != 0:
        err = ctypes.get_errno()
        return False, (
            f"mlockall failed: {os.strerror(err)} (raise the memlock limit, ulimit -l); "
            "running with pageable memory"
        )
    return True, "memory locked (mlockall)"


def unlock_memory() -> None:
    """``munlockall()``: undo :func:`lock_memory` (nothing happens where it is missing)."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True).munlockall()


def set_timer_slack(ns: int) -> int | None:
    """Set this thread's timer slack (how late the kernel may fire its sleeps), ns.

    The default of 50 µs delays every timed wake-up of the loop by about that much.

    :returns: the previous slack, ns, or ``None`` where prctl is not available.
    """
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
        previous = int(libc.prctl(_PR_GET_TIMERSLACK, 0, 0, 0, 0))
        if previous < 0 or libc.prctl(_PR_SET_TIMERSLACK, ns, 0, 0, 0) != 0:
            return None
    except (OSError, AttributeError):
        return None
    return previous


def fifo_for_threads(
    threads: dict[int, str], priority: int
) -> tuple[bool, str, Callable[[], None]]:
    """Run these other threads of this process (native id → name) under ``SCHED_FIFO`` at
    ``priority`` (the loop's own minus one).

    Python threads share one GIL: a thread of normal scheduling that wants it makes the loop
    hand it over at its next blocking call, and the loop then waits until that thread gets a
    CPU, behind every busy process there. At a SCHED_FIFO priority of its own it gets the CPU
    at once, holds the GIL for its few µs and sleeps again. A 20 ms stall (a safe stop on
    ``overrun_streak``) came from the event echo's thread waiting for a CPU so.

    :return: ``(ok, message, restore)``; ``restore()`` gives every thread it changed its
        scheduling before back (threads that ended meanwhile are skipped).
    """
    previous: list[tuple[int, int, int]] = []

    def restore() -> None:
        for native_id, policy, level in previous:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(native_id, policy, os.sched_param(level))

    done = []
    for native_id, name in sorted(threads.items()):
        try:
            before = os.sched_getscheduler(native_id), os.sched_getparam(native_id)
            os.sched_setscheduler(native_id, os.SCHED_FIFO, os.sched_param(priority))
        except (OSError, AttributeError) as exc:
            return False, f"thread {name!r} not set to SCHED_FIFO {priority}: {exc}", restore
        previous.append((native_id, before[0], before[1].sched_priority))
        done.append(name)
    message = f"SCHED_FIFO priority {priority} for the other threads ({', '.join(done)})"
    return True, message, restore


def pin_cpu(cpu: int) -> tuple[bool, str]:
    """Pin this process to one CPU."""
    try:
        os.sched_setaffinity(0, {cpu})
    except (OSError, ValueError) as exc:
        return False, f"CPU affinity {cpu} not set: {exc}"
    return True, f"pinned to CPU {cpu}"


def apply_realtime(
    priority: int | None, mlockall: bool, cpu: int | None
) -> list[tuple[bool, str]]:
    """Apply the configured settings in turn; one ``(ok, message)`` per requested setting."""
    results = []
    if cpu is not None:
        results.append(pin_cpu(cpu))
    if mlockall:
        results.append(lock_memory())
    if priority is not None:
        results.append(set_fifo_priority(priority))
    return results
