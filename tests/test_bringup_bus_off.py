"""A bus-off during bring-up that the controller reports only by error frame (issue C3).

SocketCAN reports bus-off by an error frame (``CAN_ERR_BUSOFF``) and the restart after
``restart-ms`` by another (``CAN_ERR_RESTARTED``); sends meanwhile do not fail, their frames
are lost. :class:`SocketCanBusOff` does that on the lockstep medium: at a chosen SDO request
it delivers the bus-off error frame to every port, loses that request and every frame to the
drives until the restart, and delivers the restart error frame ``restart_ms`` later (never,
with ``None``).
"""

from __future__ import annotations

import struct

import can
import pytest
from test_driver_bringup import SimRig

from cia402.objects import State
from drivers.errors import BringUpError, BringUpTimeout
from drivers.events import Level
from virtual_bus.faults import error_frame

MS = 1_000_000
#: node 2's SDO write of 0x1017 heartbeat producer time (configure, before the protection)
TRIGGER = (0x602, 0x1017, 0)


class SocketCanBusOff:
    """Sits in front of every simulated drive's port callback (see the module docstring)."""

    def __init__(self, rig: SimRig, restart_ms: float | None) -> None:
        self.rig = rig
        self.restart_ms = restart_ms
        self.off = False
        self.fired = False
        for drive in rig.drives:
            port = next(p for p in rig.medium._receivers if p.on_frame == drive.on_frame)
            port.on_frame = self._front(drive.on_frame)

    def _front(self, on_frame: object) -> object:
        def front(msg: can.Message) -> None:
            if not self.fired and self._is_trigger(msg):
                self.fired = True
                self._bus_off()
            if not self.off:
                on_frame(msg)  # type: ignore[operator]

        return front

    @staticmethod
    def _is_trigger(msg: can.Message) -> bool:
        if msg.arbitration_id != TRIGGER[0] or len(msg.data) != 8:
            return False
        command, index, sub = struct.unpack_from("<BHB", msg.data)
        return command & 0xE0 == 0x20 and (index, sub) == TRIGGER[1:]

    def _bus_off(self) -> None:
        medium = self.rig.medium
        self.off = True
        now = medium.now_ns()
        medium.deliver_error(error_frame("bus_off"), now)
        if self.restart_ms is not None:
            medium.schedule(now + round(self.restart_ms * MS), self._restart)

    def _restart(self) -> None:
        self.off = False
        medium = self.rig.medium
        medium.deliver_error(error_frame("restarted"), medium.now_ns())


def test_a_bus_off_with_a_restart_is_waited_out_and_the_step_sent_again() -> None:
    """Measured before: ``node 2: no SDO response within 0.05 s (write 0x1017 ...)``, a timeout
    that named the step but not the bus-off."""
    rig = SimRig(safe_stop_timeout_s=0.5)
    try:
        SocketCanBusOff(rig, restart_ms=100.0)
        rig.group.bring_up()
        assert all(d.state is State.OPERATION_ENABLED for d in rig.drives)
        warnings = rig.events.texts(Level.WARN)
        assert any(
            t.startswith("write 0x1017") and "no reply while the CAN controller reported bus-off"
            in t for t in warnings
        ), warnings
        assert any("reported bus-off 1 time(s) while SDO ran" in t for t in warnings), warnings
        assert any("the CAN controller restarted: sending again" in t
                   for t in rig.events.texts(Level.INFO, "cia402.node2"))
    finally:
        rig.group.shutdown()
        rig.close()


def test_a_bus_off_without_a_restart_ends_bring_up_naming_bus_off() -> None:
    rig = SimRig(safe_stop_timeout_s=0.2)
    try:
        SocketCanBusOff(rig, restart_ms=None)
        with pytest.raises(BringUpError) as raised:
            rig.group.bring_up()
        assert not isinstance(raised.value, BringUpTimeout)
        text = str(raised.value)
        assert text.startswith("node 2: write 0x1017"), text
        wanted = ": bus-off: the CAN controller reported bus-off and did not restart within 0.2 s ("
        assert wanted in text, text
        assert "\n" not in text
        assert all(d.state is not State.OPERATION_ENABLED for d in rig.drives)
    finally:
        rig.close()
