"""The simulated drive's object dictionary: the EDS in a ``canopen.LocalNode`` and its SDO server.

The objects come from the shipped EDS (nothing hand-written); ``LocalNode``'s SDO server answers
every request, on a :class:`~virtual_bus.drive_network.PortNetwork` (no bus: frames go to the
drive's port). The drive's live objects (controlword, statusword, actual values...) are not
stored here: SDO reads and writes of them go to the handlers the drive binds
(:meth:`DriveDictionary.bind`). Writes are checked against the EDS limits first, and writes of
PDO parameters against CiA 301 (:func:`~virtual_bus.drive_pdo.check_pdo_write`).
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from pathlib import Path

import canopen
from canopen.objectdictionary import ODVariable
from canopen.sdo import SdoAbortedError
from canopen.sdo.constants import ABORT_VALUE_TOO_HIGH, ABORT_VALUE_TOO_LOW

from cia402 import objects
from virtual_bus.drive_network import PortNetwork
from virtual_bus.drive_pdo import check_pdo_write, is_pdo_parameter

#: Objects the simulated drive reads or serves, so an EDS given for it must define them.
REQUIRED_OBJECTS: tuple[int, ...] = (
    objects.DEVICE_TYPE.index,
    objects.ERROR_REGISTER.index,
    objects.PREDEFINED_ERROR_FIELD.index,
    objects.COB_ID_SYNC.index,
    objects.COMMUNICATION_CYCLE_PERIOD.index,
    objects.COB_ID_EMCY.index,
    objects.CONSUMER_HEARTBEAT.index,
    objects.HEARTBEAT_PRODUCER.index,
    objects.IDENTITY.index,
    objects.RPDO_COMM_BASE,
    objects.RPDO_MAP_BASE,
    objects.TPDO_COMM_BASE,
    objects.TPDO_MAP_BASE,
    objects.ABORT_CONNECTION_OPTION.index,
    objects.ERROR_CODE.index,
    objects.CONTROLWORD.index,
    objects.STATUSWORD.index,
    objects.QUICK_STOP_OPTION.index,
    objects.MODES_OF_OPERATION.index,
    objects.MODES_OF_OPERATION_DISPLAY.index,
    objects.POSITION_ACTUAL.index,
    objects.VELOCITY_ACTUAL.index,
    objects.TARGET_TORQUE.index,
    objects.MAX_TORQUE.index,
    objects.TORQUE_DEMAND.index,
    objects.RATED_TORQUE.index,
    objects.TORQUE_ACTUAL.index,
    objects.DC_LINK_VOLTAGE.index,
    objects.POSITION_ENCODER_RESOLUTION.index,
    objects.GEAR_RATIO.index,
    objects.INTERPOLATION_PERIOD_VALUE.index,
    objects.SUPPORTED_DRIVE_MODES.index,
)

#: ``reader(subindex)`` → the value, or ``None`` to let the EDS answer.
Reader = Callable[[int], int | None]
#: ``writer(subindex, value)``; raises :class:`SdoAbortedError` to refuse.
Writer = Callable[[int, int], None]


class DriveDictionary:
    """The object dictionary and SDO server of one simulated drive.

    :param node_id: the node id (SDO COB-IDs 0x580/0x600 + id).
    :param eds: the EDS file.
    :param transmit: sends a frame ``(can_id, data)`` on the drive's port.
    :raises canopen.ObjectDictionaryError: if the EDS cannot be read (never for the shipped one).
    """

    def __init__(self, node_id: int, eds: Path, transmit: Callable[[int, bytes], None]) -> None:
        self._node = canopen.LocalNode(node_id, str(eds))
        self.od = self._node.object_dictionary
        self._network = PortNetwork(transmit)
        self._network.add_node(self._node)
        # canopen's NmtSlave runs the heartbeat on the bus's send_periodic thread (wall clock)
        # and sends no boot-up after a reset; the drive owns NMT and the heartbeat itself.
        self._network.unsubscribe(0, self._node.nmt.on_command)
        self._node._write_callbacks.remove(self._node.nmt.on_write)
        self._node.add_read_callback(self._on_sdo_read)
        self._node.add_write_callback(self._on_sdo_write)
        self._readers: dict[int, Reader] = {}
        self._writers: dict[int, Writer] = {}
        self._pdo_changed: Callable[[], None] = _nothing

    def bind(
        self,
        readers: dict[int, Reader],
        writers: dict[int, Writer],
        pdo_changed: Callable[[], None],
    ) -> None:
        """Route SDO access of the live objects to the drive.

        :param readers: index → reader of the objects the drive keeps itself.
        :param writers: index → writer of the objects whose writes the drive acts on.
        :param pdo_changed: called after a PDO parameter was written.
        """
        self._readers = readers
        self._writers = writers
        self._pdo_changed = pdo_changed

    def notify(self, can_id: int, data: bytearray, timestamp: float) -> None:
        """An SDO request to this node (port callback)."""
        self._network.notify(can_id, data, timestamp)

    def entry(self, index: int, subindex: int) -> ODVariable:
        """The EDS entry of an object."""
        obj = self.od[index]
        return obj if isinstance(obj, ODVariable) else obj[subindex]

    def raw(self, index: int, subindex: int) -> int:
        """The stored (or EDS default) integer value of an object."""
        value = self.entry(index, subindex).decode_raw(self._node.get_data(index, subindex))
        return int(value)

    def default(self, index: int, subindex: int = 0) -> int:
        """The EDS default of an integer object."""
        return int(self.entry(index, subindex).default or 0)

    def store(self, index: int, subindex: int) -> Callable[[int], None]:
        """A setter that stores a value of the object (what an RPDO does for a plain object)."""
        od = self.entry(index, subindex)
        data_store = self._node.data_store

        def store_value(value: int) -> None:
            data_store.setdefault(index, {})[subindex] = od.encode_raw(value)

        return store_value

    def reset_application(self) -> None:
        """Power-on values of every object (NMT reset node)."""
        self._node.data_store.clear()

    def reset_communication(self, heartbeat_ms: int | None) -> None:
        """Power-on values of the communication objects 0x1000–0x1FFF (NMT reset communication).

        :param heartbeat_ms: the drive's stored 0x1017, or ``None`` for the EDS default.
        """
        data_store = self._node.data_store
        for index in [i for i in data_store if i < 0x2000]:
            del data_store[index]
        if heartbeat_ms is not None:
            data_store[objects.HEARTBEAT_PRODUCER.index] = {0: struct.pack("<H", heartbeat_ms)}

    def _on_sdo_read(self, *, index: int, subindex: int, od: ODVariable) -> int | None:
        reader = self._readers.get(index)
        return reader(subindex) if reader is not None else None

    def _on_sdo_write(
        self, *, index: int, subindex: int, od: ODVariable, data: bytes | bytearray
    ) -> None:
        """LocalNode write callback: validate (raise SdoAbortedError to refuse), then act."""
        value = od.decode_raw(bytes(data))
        if isinstance(value, int):
            if od.min is not None and value < od.min:
                raise SdoAbortedError(ABORT_VALUE_TOO_LOW)
            if od.max is not None and value > od.max:
                raise SdoAbortedError(ABORT_VALUE_TOO_HIGH)
        if is_pdo_parameter(index):
            check_pdo_write(self.od, self.raw, index, subindex, int(value))
            self._pdo_changed()
        writer = self._writers.get(index)
        if writer is not None and isinstance(value, int):
            writer(subindex, value)


def _nothing() -> None:
    """No PDO listener yet."""
