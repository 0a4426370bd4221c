"""The interpreter of a process that serves the virtual bus on the wall clock.

A collection of the generation that holds the frames in flight took 6–10 ms in the broker
hosting the drives (measured with ``gc.callbacks``): ten periods of a 1 kHz host loop without
feedback, a ``feedback_missing`` safe stop. The frame path (records, messages, the medium's
events, the drives' SYNC/PDO path) makes no reference cycles (``tests/test_serving.py``), so
reference counting frees everything it allocates, and the collector is not needed while
serving: what set-up built is frozen, collection is off until serving ends.
"""

from __future__ import annotations

import contextlib
import gc
from collections.abc import Iterator


@contextlib.contextmanager
def without_collector() -> Iterator[None]:
    """Freeze what was built, disable the cyclic collector; restore both on exit."""
    was_enabled = gc.isenabled()
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        yield
    finally:
        gc.unfreeze()
        if was_enabled:
            gc.enable()
