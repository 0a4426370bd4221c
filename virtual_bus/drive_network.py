"""The simulated drive's transport seam: a :class:`canopen.Network` with no bus.

``canopen.LocalNode`` sends its SDO responses through its network; this one hands them to the
drive's port instead of a python-can bus (:mod:`virtual_bus.drive_dictionary` builds it). A
module of its own because a class compiled by mypyc (psmc_native.py) cannot derive from
``canopen.Network`` (a ``MutableMapping``).
"""

from __future__ import annotations

from collections.abc import Callable

import canopen


class PortNetwork(canopen.Network):
    """A canopen network with no bus: what canopen sends goes to ``transmit``."""

    def __init__(self, transmit: Callable[[int, bytes], None]) -> None:
        super().__init__(None)
        self._transmit = transmit

    def send_message(self, can_id: int, data: bytes | bytearray, remote: bool = False) -> None:
        """Hand a frame of the node's services (SDO responses, EMCY) to the port."""
        self._transmit(can_id, bytes(data))
