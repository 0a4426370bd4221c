"""No drive is enabled before a host heartbeat went out after its consumer was armed (C5).

A CiA 301 heartbeat consumer (0x1016) watches from the first heartbeat it receives. With a
slow host heartbeat (1 s here; the periodic task beats at the start of bring-up, before the
NMT reset that clears 0x1016, and next 1 s later) the drives were enabled within a few ms of
the last consumer being armed, unwatched: a host that died then left them enabled for good.
"""

from __future__ import annotations

import struct

import can
from test_driver_bringup import NO_WATCHDOGS, SimRig

from cia402.objects import State
from virtual_bus.port import Port

MS = 1_000_000
HOST_HEARTBEAT = 0x77F


class Recorder:
    """Every frame on the medium, with its time."""

    def __init__(self, rig: SimRig) -> None:
        self.frames: list[tuple[int, int, bytes]] = []
        self.port = Port(rig.medium, self._on_frame, name="recorder")

    def _on_frame(self, msg: can.Message) -> None:
        self.frames.append((round(msg.timestamp * 1e9), msg.arbitration_id, bytes(msg.data)))

    def sdo_download(self, node: int, index: int, sub: int, value: int | None = None) -> int:
        """Time of the first SDO download request of (index, sub) [= value] to ``node``."""
        for t, can_id, data in self.frames:
            if can_id != 0x600 + node or len(data) != 8 or data[0] & 0xE0 != 0x20:
                continue
            if struct.unpack_from("<HB", data, 1) != (index, sub):
                continue
            if value is None or struct.unpack_from("<I", data, 4)[0] == value:
                return t
        raise AssertionError(f"no download of 0x{index:04X}:{sub} to node {node}")

    def beats(self) -> list[int]:
        return [t for t, can_id, _ in self.frames if can_id == HOST_HEARTBEAT]


def slow_heartbeat_rig() -> SimRig:
    return SimRig(
        drive_options=NO_WATCHDOGS, host_heartbeat_period_s=1.0, consumer_heartbeat_s=3.0
    )


def test_every_drive_sees_a_host_heartbeat_between_its_consumer_and_its_enable() -> None:
    rig = slow_heartbeat_rig()
    recorder = Recorder(rig)
    try:
        rig.group.bring_up()
        beats = recorder.beats()
        for node in (1, 2):
            armed = recorder.sdo_download(node, 0x1016, 1)
            enabled = recorder.sdo_download(node, 0x6040, 0, 0x000F)
            assert any(armed < beat < enabled for beat in beats), (node, armed, enabled, beats)
    finally:
        rig.group.shutdown()
        rig.close()


def test_a_host_that_dies_right_after_bring_up_is_caught_by_every_consumer() -> None:
    rig = slow_heartbeat_rig()
    try:
        rig.group.bring_up()
        assert all(d.state is State.OPERATION_ENABLED for d in rig.drives)
        rig.group.host_heartbeat.stop()  # the host is gone: no beat after bring-up's own
        rig.medium.advance_to(rig.medium.now_ns() + 3100 * MS)
        # the consumer's reaction, 0x6007 = 3 (quick stop): the power stage off
        assert all(d.state is State.SWITCH_ON_DISABLED for d in rig.drives), [
            d.state for d in rig.drives
        ]
    finally:
        rig.close()
