"""What the gateway last commanded each drive, read from a run's ``/can/tx`` frames.

The safe stop's promise (DESIGN.md "Drive-side protection") checked from the log: the last
controlword sent to each node, by RPDO1 (bytes 0–1 of COB-ID 0x200 + node) or by an SDO
download of 0x6040 (COB-ID 0x600 + node), must disable it. Used by tests and
``tools/fault_campaign.py``.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from cia402 import objects
from cia402.objects import is_disabling

_SDO_DOWNLOAD_2_BYTES = 0x2B


@dataclass(frozen=True)
class LastControlword:
    """The last controlword the gateway sent to one node.

    :param node_id: CANopen node id.
    :param value: 0x6040, or ``None`` when none was sent.
    :param via: ``"RPDO"`` or ``"SDO"`` (empty when none was sent).
    :param t_ns: when it was sent (log time of the frame), ns.
    """

    node_id: int
    value: int | None
    via: str
    t_ns: int

    @property
    def disabling(self) -> bool:
        """It disables the drive (see :func:`cia402.objects.is_disabling`)."""
        return self.value is not None and is_disabling(self.value)


def last_controlwords(frames_tx: Any, node_ids: Iterable[int]) -> dict[int, LastControlword]:
    """Per node, the last controlword in ``frames_tx`` (``LogData.frames_tx``, in time order)."""
    result = {node: LastControlword(node, None, "", 0) for node in node_ids}
    for frame in frames_tx:
        can_id = int(frame["id"])
        data = bytes(frame["data"][: int(frame["dlc"])])
        node = can_id - objects.COB_RPDO1
        if node in result and len(data) >= 2:
            value = int.from_bytes(data[:2], "little")
            result[node] = LastControlword(node, value, "RPDO", int(frame["t_ns"]))
            continue
        node = can_id - objects.COB_SDO_RX
        if (
            node in result
            and len(data) == 8
            and data[0] == _SDO_DOWNLOAD_2_BYTES
            and int.from_bytes(data[1:3], "little") == objects.CONTROLWORD.index
            and data[3] == objects.CONTROLWORD.subindex
        ):
            value = int.from_bytes(data[4:6], "little")
            result[node] = LastControlword(node, value, "SDO", int(frame["t_ns"]))
    return result
