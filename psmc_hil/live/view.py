"""What ``--live`` and ``--pace`` make of one run: the log's sinks and the lockstep pacing.

Checked before anything moves (bad values: :class:`~psmc_hil.live.address.LiveOptionError`,
exit 2); the address served is reported on ``psmc_hil.report.products`` (stdout at the CLI,
also with ``-q``: it is what ``--live`` asked for, and a port 0 is known by it alone).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from psmc_hil.cli_logging import PRODUCTS
from psmc_hil.clock import Clock
from psmc_hil.live.address import (
    LiveOptionError,
    check_pace,
    parse_live,
    require_sdk,
    reserve,
)
from psmc_hil.live.pacing import PacedClock
from psmc_hil.live.server import FoxgloveServerSpec
from psmc_hil.log.sinks import SinkSpec
from psmc_hil.options import RunOptions

_REPORT = logging.getLogger(PRODUCTS)
#: Lockstep with ``--live`` and no ``--pace``: simulated time at wall-clock speed.
DEFAULT_PACE = 1.0


@dataclass(frozen=True)
class LiveView:
    """:param sinks: the log's sinks (the Foxglove server). :param pace: lockstep pace, or None."""

    sinks: tuple[SinkSpec, ...] = ()
    pace: float | None = None

    def paced(self, clock: Clock) -> Clock:
        """``clock`` paced to the wall clock when a pace applies, else ``clock`` itself."""
        return clock if self.pace is None else PacedClock(clock, self.pace)


def live_view(options: RunOptions, lockstep: bool) -> LiveView:
    """The live view ``options`` ask for (none without ``live``/``pace``).

    :param lockstep: the run is on simulated time (the only one a pace applies to).
    :raises LiveOptionError: a bad address or pace, a port in use, ``pace`` on a real-time
        run, or foxglove-sdk missing.
    """
    pace = None if options.pace is None else check_pace(options.pace)
    if pace is not None and not lockstep:
        raise LiveOptionError("--pace paces a lockstep run; a real-time run keeps the wall clock")
    if options.live is None:
        return LiveView(pace=pace)
    address = parse_live(options.live)
    require_sdk()
    bound = reserve(address)
    _REPORT.info(
        "psmc-hil: live view: %s (Foxglove: Open connection, Foxglove WebSocket)", bound.url
    )
    spec = FoxgloveServerSpec(bound.host, bound.port)
    return LiveView((spec,), (DEFAULT_PACE if pace is None else pace) if lockstep else None)
