"""The host's own CANopen heartbeat (0x700 + host node id), produced apart from the loop.

Sent through python-can's ``send_periodic``: on SocketCAN a kernel BCM task bound to the
gateway's socket (it keeps beating while the loop stalls, and stops when the process dies,
kill -9 included, because the socket closes); on the in-process virtual bus a medium timer
on the simulated clock (lockstep stays deterministic); on other interfaces python-can's
thread, which also dies with the process. The drives' consumer (0x1016, armed by
:mod:`drivers.cia402.protection`) stops them when it goes silent.
"""

from __future__ import annotations

import contextlib
from typing import Final

import can
from can.broadcastmanager import CyclicSendTaskABC

from drivers.cia402 import objects
from drivers.cia402.objects import NmtState


class HostHeartbeat:
    """One periodic task sending the host's heartbeat with NMT state operational.

    :param bus: the bus the drives are on.
    :param node_id: the host's node id.
    :param period_s: heartbeat period, s.
    """

    STATE: Final = bytes((NmtState.OPERATIONAL,))

    def __init__(self, bus: can.BusABC, node_id: int, period_s: float) -> None:
        self.message = can.Message(
            arbitration_id=objects.COB_HEARTBEAT + node_id, data=self.STATE, is_extended_id=False
        )
        self._bus = bus
        self._period_s = period_s
        self._task: CyclicSendTaskABC | None = None

    @property
    def running(self) -> bool:
        """Whether the task runs."""
        return self._task is not None

    def start(self) -> None:
        """Start beating (the first frame goes out now). Idempotent.

        :raises can.CanError: the bus refused the task.
        """
        if self._task is None:
            self._task = self._bus.send_periodic(self.message, self._period_s)

    def stop(self) -> None:
        """Stop beating: the drives' consumers will then time out. Idempotent, never raises."""
        task, self._task = self._task, None
        if task is not None:
            with contextlib.suppress(can.CanError):
                task.stop()
