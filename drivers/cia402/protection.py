"""Drive-side protection armed at bring-up: the drive stops by itself when the host goes silent.

DESIGN.md "Drive-side protection" (CiA 301 / CiA 402). On every drive:

- 0x1016:01 consumer heartbeat time = ``host_node_id << 16 | time_ms``: the drive watches the
  host's heartbeat (:mod:`drivers.cia402.host_heartbeat`) and raises a heartbeat event
  (EMCY 0x8130) when it is missing for ``time_ms``;
- 0x6007 abort connection option code: what the drive does on that event (1 fault, 2 disable
  voltage, 3 quick stop; the drive's manual lists what it supports).

Each is written and read back. A drive that refuses either (SDO abort, or a different value
read back) is refused with a :class:`~drivers.errors.BringUpError`, unless
``allow_unprotected``: then it runs with what it accepted and the gap is reported as a WARN.
"""

from __future__ import annotations

from collections.abc import Callable

from cia402 import objects
from cia402.objects import ODVar
from drivers.cia402.bringup import NodeSteps
from drivers.errors import BringUpError, BringUpTimeout
from drivers.events import Level

_ABORT_OPTIONS = {0: "no action", 1: "fault", 2: "disable voltage", 3: "quick stop"}


def abort_option_label(option: int) -> str:
    """``3 (quick stop)``; manufacturer-specific (negative) and other codes by number."""
    name = _ABORT_OPTIONS.get(option, "manufacturer-specific" if option < 0 else "reserved")
    return f"{option} ({name})"


def _write_verified(steps: NodeSteps, var: ODVar, value: int, show: Callable[[int], str]) -> str:
    """Write ``var`` and read it back; '' when it holds, else why not (a timeout propagates)."""
    try:
        steps.write(var, value)
        read = steps.read(var)
    except BringUpTimeout:
        raise
    except BringUpError as exc:
        return f"{var.label()} refused: {exc.detail}"
    if read != value:
        return f"{var.label()} reads back {show(read)}, wrote {show(value)}"
    return ""


def arm(steps: NodeSteps) -> str:
    """Write and verify 0x1016:01 and 0x6007 on one drive; returns what protects it.

    :returns: e.g. ``heartbeat consumer 300 ms on host node 127, 0x6007 = 3 (quick stop)``.
    :raises BringUpError: the drive refused one and ``allow_unprotected`` is false.
    :raises BringUpTimeout: the drive stopped answering.
    """
    settings = steps.settings
    host = settings.host_node_id
    ms = settings.consumer_heartbeat_ms
    entry = objects.consumer_heartbeat_entry(host, ms)
    option = settings.abort_connection_option
    steps.info(f"consumer heartbeat: host node {host}, {ms} ms (0x1016:01 = 0x{entry:08X})")
    consumer_gap = _write_verified(
        steps, objects.CONSUMER_HEARTBEAT, entry, lambda value: f"0x{value:08X}"
    )
    steps.info(f"abort connection option code = {abort_option_label(option)}")
    option_gap = _write_verified(
        steps, objects.ABORT_CONNECTION_OPTION, option, abort_option_label
    )
    consumer = f"heartbeat consumer {ms} ms on host node {host}"
    parts = [
        "no heartbeat consumer" if consumer_gap else consumer,
        "0x6007 not set" if option_gap else f"0x6007 = {abort_option_label(option)}",
    ]
    summary = ", ".join(parts)
    gaps = [gap for gap in (consumer_gap, option_gap) if gap]
    if gaps:
        if not settings.allow_unprotected:
            raise BringUpError(
                steps.node_id,
                "drive-side protection",
                f"{'; '.join(gaps)}: the drive would not stop by itself if the host went "
                "silent (set drives.allow_unprotected: true to run anyway)",
            )
        steps.events.event(
            Level.WARN, steps.name, f"unprotected ({'; '.join(gaps)}), allowed: {summary}"
        )
    else:
        steps.info(f"protected: {summary}")
    return summary
