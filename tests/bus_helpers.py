"""Small helpers the bus tests share: a standard frame, and waiting for a condition."""

from __future__ import annotations

import time
from collections.abc import Callable

import can


def std(can_id: int, data: bytes = b"") -> can.Message:
    """A standard-id data frame."""
    return can.Message(arbitration_id=can_id, is_extended_id=False, data=data)


def wait_for(predicate: Callable[[], object], timeout: float = 5.0) -> bool:
    """Poll ``predicate`` every 5 ms until it is true (True) or ``timeout`` s pass (False)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.005)
    return False
