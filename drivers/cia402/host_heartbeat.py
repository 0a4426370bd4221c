"""The host's own CANopen heartbeat (0x700 + host node id), produced apart from the loop.

Sent through python-can's ``send_periodic``: on SocketCAN a kernel BCM task bound to the
gateway's socket (it keeps beating while the loop stalls, and stops when the process dies,
kill -9 included, because the socket closes); on the in-process virtual bus a medium timer
on the simulated clock (lockstep stays deterministic); on other interfaces python-can's
thread, which also dies with the process. The drives' consumer (0x1016, armed by
:mod:`drivers.cia402.protection`) stops them when it goes silent.

python-can's thread stops for good at the first send that fails (a bus-off), with a traceback
on stderr; a short bus-off during the run would then silence the host for good and stop
healthy drives. So the thread's task sends through :class:`_LossySender`: a beat the bus
refuses is lost, as the kernel's would be, and the next one goes out once the bus is back.
"""

from __future__ import annotations

import contextlib
from typing import Final

import can
from can.broadcastmanager import (
    CyclicSendTaskABC,
    RestartableCyclicTaskABC,
    ThreadBasedCyclicSendTask,
)

from cia402 import objects
from cia402.objects import NmtState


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
            task = self._bus.send_periodic(self.message, self._period_s, autostart=False)
            if isinstance(task, ThreadBasedCyclicSendTask):
                task.bus = _LossySender(task.bus)  # type: ignore[assignment]  # duck-typed send
            if isinstance(task, RestartableCyclicTaskABC):
                task.start()
            else:  # an interface's own task that only starts when made
                task = self._bus.send_periodic(self.message, self._period_s)
            self._task = task

    def beat_now(self) -> None:
        """Send one heartbeat now, outside the period (bring-up: once every consumer is armed).

        :raises can.CanError: the bus refused it.
        """
        self._bus.send(self.message)

    def stop(self) -> None:
        """Stop beating: the drives' consumers will then time out. Idempotent, never raises."""
        task, self._task = self._task, None
        if task is not None:
            with contextlib.suppress(can.CanError):
                task.stop()


class _LossySender:
    """``send`` of a bus, dropping a frame the bus refuses (python-can's periodic thread)."""

    def __init__(self, bus: can.BusABC) -> None:
        self._bus = bus

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        with contextlib.suppress(can.CanError):
            self._bus.send(msg, timeout)
