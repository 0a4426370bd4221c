"""The simulated drive's NMT slave and error-control producer (CiA 301): state, commands,
boot-up message and heartbeat.

NMT commands addressed to the node (or to all, node 0) change its state; *stopped* and the
resets while the drive is enabled first act as 0x6007 says (the drive's
:meth:`NmtHooks.connection_lost`). A reset ends in the boot-up message and *pre-operational*;
the heartbeat producer (0x1017) runs on the port's timers (:mod:`virtual_bus.drive_timers`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

from cia402.objects import COB_HEARTBEAT, NmtCommand, NmtState
from virtual_bus.drive_timers import Clock, HeartbeatProducer

_BOOT_UP = bytes((NmtState.BOOT_UP,))


class NmtHooks(Protocol):
    """What the drive does on the NMT commands that reach its application."""

    def connection_lost(self) -> None:
        """NMT *stopped* or a reset while enabled: the 0x6007 reaction."""

    def reset_node(self) -> None:
        """Power-on values of everything, then :meth:`NmtSlave.boot`."""

    def reset_communication(self) -> None:
        """Power-on values of the communication objects, then :meth:`NmtSlave.boot`."""

    def nmt_changed(self) -> None:
        """The NMT state changed (a pending synchronous RPDO is dropped)."""


class NmtSlave:
    """NMT state of one node and its boot-up and heartbeat frames.

    :param node_id: the node id (heartbeat COB-ID 0x700 + id).
    :param transmit: sends ``(can_id, data)`` on the drive's port.
    :param hooks: the drive's reactions.
    """

    def __init__(
        self, node_id: int, transmit: Callable[[int, bytes], None], hooks: NmtHooks
    ) -> None:
        self._node_id = node_id
        self._cob_id = COB_HEARTBEAT + node_id
        self._transmit = transmit
        self._hooks = hooks
        self.state = int(NmtState.BOOT_UP)
        self._heartbeat = HeartbeatProducer(self._beat)

    def on_command(self, data: bytearray) -> None:
        """An NMT frame (COB-ID 0); commands for other nodes and malformed frames are ignored."""
        if len(data) != 2 or data[1] not in (0, self._node_id):
            return
        command = data[0]
        hooks = self._hooks
        if command == NmtCommand.START:
            self.set_state(NmtState.OPERATIONAL)
        elif command == NmtCommand.STOP:
            hooks.connection_lost()
            self.set_state(NmtState.STOPPED)
        elif command == NmtCommand.ENTER_PRE_OPERATIONAL:
            self.set_state(NmtState.PRE_OPERATIONAL)
        elif command == NmtCommand.RESET_NODE:
            hooks.connection_lost()
            hooks.reset_node()
        elif command == NmtCommand.RESET_COMMUNICATION:
            hooks.connection_lost()
            hooks.reset_communication()

    def set_state(self, state: int) -> None:
        """Enter NMT ``state`` (:class:`~cia402.objects.NmtState`)."""
        if state != self.state:
            self.state = state
            self._hooks.nmt_changed()

    def boot(self, clock: Clock | None, heartbeat_ms: int) -> None:
        """Boot-up message now (a frame, not a timer: lockstep bring-up), then pre-operational.

        :param clock: the drive's port (``None`` before it is started: no heartbeat).
        :param heartbeat_ms: producer heartbeat time 0x1017, ms.
        """
        self.state = int(NmtState.BOOT_UP)
        self._transmit(self._cob_id, _BOOT_UP)
        self.set_state(NmtState.PRE_OPERATIONAL)
        self.restart_heartbeat(clock, heartbeat_ms)

    def restart_heartbeat(self, clock: Clock | None, period_ms: int) -> None:
        """(Re)start the heartbeat producer with ``period_ms`` (0 stops it) from now."""
        self._heartbeat.restart(clock, period_ms)

    def _beat(self) -> None:
        self._transmit(self._cob_id, bytes((self.state,)))
