"""PDO layouts of a simulated drive, compiled from the mapping in its object dictionary.

``canopen.LocalNode`` keeps the PDO parameters (0x1400–0x1403, 0x1600–0x1603, 0x1800–0x1803,
0x1A00–0x1A03) as plain objects and never transmits. The drive compiles them into one
``struct.Struct`` per PDO here, from the mapped objects' data types and sizes (nothing is
hard-coded), each time a PDO parameter was written: remapping over SDO by the CiA 301 sequence
changes the frames from the next SYNC on. :func:`check_pdo_write` refuses (with the SDO abort
code a CANopen device gives) the writes that would break a PDO on the way.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass, field

from canopen.objectdictionary import ObjectDictionary, ODVariable
from canopen.sdo import SdoAbortedError
from canopen.sdo.constants import (
    ABORT_APPLICATION_DEVICE_STATE,
    ABORT_INVALID_VALUE,
    ABORT_PDO_CANNOT_MAP,
    ABORT_PDO_LENGTH_EXCEEDED,
)

from cia402 import objects
from cia402.objects import (
    BOOLEAN_TYPE,
    COB_ID_11BIT_MASK,
    COB_ID_EXTENDED,
    INTEGER_FORMATS,
    PDO_COB_ID_INVALID,
    PDO_COB_ID_MASK,
    PDO_COMM_COB_ID,
    PDO_COMM_TRANSMISSION_TYPE,
    PDO_COUNT,
    PDO_MAP_COUNT,
    TRANSMISSION_TYPE_EVENT_MIN,
    TRANSMISSION_TYPE_SYNC_MAX,
    mapping_entry_fields,
)

#: struct codes of the CANopen types a PDO can carry (CiA 301 data types).
_CODES: dict[int, str] = {
    BOOLEAN_TYPE: "B",  # one byte in a PDO
    **{code: fmt[1:] for code, fmt in INTEGER_FORMATS.items()},
}


def packable(var: ODVariable) -> bool:
    """``True`` when the object's data type can be packed into a PDO by this drive."""
    return var.data_type in _CODES


RawReader = Callable[[int, int], int]
ValuesFactory = Callable[[tuple[tuple[int, int], ...]], Callable[[], tuple[int, ...]]]
SetterFactory = Callable[[int, int], Callable[[int], None]]


@dataclass
class TpdoLayout:
    """One enabled TPDO: its COB-ID, its SYNC divider and how to pack it.

    :param cob_id: 11-bit identifier.
    :param transmission_type: 0 (on SYNC when changed) or 1–240 (every n-th SYNC).
    :param packer: ``struct`` of the mapped objects, in order.
    :param values: returns the mapped objects' current values, in order.
    """

    cob_id: int
    transmission_type: int
    packer: struct.Struct
    values: Callable[[], tuple[int, ...]]
    _count: int = 0
    _last: bytes | None = field(default=None, repr=False)

    def pack_on_sync(self) -> bytes | None:
        """The frame data to send on this SYNC, or ``None`` if this SYNC is not its turn."""
        kind = self.transmission_type
        if kind:
            self._count += 1
            if self._count < kind:
                return None
            self._count = 0
        data = self.packer.pack(*self.values())
        if kind == 0:
            if data == self._last:
                return None
            self._last = data
        return data


@dataclass(frozen=True)
class RpdoLayout:
    """One enabled RPDO: mapped objects and how to unpack them.

    :param cob_id: 11-bit identifier.
    :param synchronous: transmission type 0–240 (applied at the next SYNC) or 254/255 (at once).
    :param unpacker: ``struct`` of the mapped objects, in order.
    :param objects: ``(index, subindex)`` per mapped object.
    :param setters: one value setter per mapped object.
    """

    cob_id: int
    synchronous: bool
    unpacker: struct.Struct
    objects: tuple[tuple[int, int], ...]
    setters: tuple[Callable[[int], None], ...] = ()

    @property
    def size(self) -> int:
        """Bytes the PDO must carry at least."""
        return self.unpacker.size

    def unpack(self, data: bytes) -> tuple[int, ...]:
        """Mapped values of a received frame (extra bytes ignored, as CiA 301 allows)."""
        return self.unpacker.unpack_from(data)


@dataclass(frozen=True)
class PdoLayout:
    """All enabled PDOs of a drive."""

    tpdos: tuple[TpdoLayout, ...]
    rpdos: dict[int, RpdoLayout] = field(default_factory=dict)


def compile_layout(
    od: ObjectDictionary, raw: RawReader, values: ValuesFactory, setter: SetterFactory
) -> PdoLayout:
    """Compile the enabled PDOs from the current PDO parameters.

    :param od: the drive's object dictionary (data types).
    :param raw: ``raw(index, subindex)`` → current integer value of a PDO parameter.
    :param values: ``values(objects)`` → callable returning the current values of the
        ``(index, subindex)`` objects, in order.
    :param setter: ``setter(index, subindex)`` → callable taking a received value.
    :return: the layout; PDOs with bit 31 set in their COB-ID or an unusable mapping are left out.
    """
    tpdos = []
    rpdos: dict[int, RpdoLayout] = {}
    for n in range(PDO_COUNT):
        cob = raw(objects.TPDO_COMM_BASE + n, PDO_COMM_COB_ID)
        if not cob & PDO_COB_ID_INVALID:
            mapped, packer = _mapping(od, raw, objects.TPDO_MAP_BASE + n)
            kind = raw(objects.TPDO_COMM_BASE + n, PDO_COMM_TRANSMISSION_TYPE)
            tpdos.append(TpdoLayout(cob & COB_ID_11BIT_MASK, kind, packer, values(mapped)))
        cob = raw(objects.RPDO_COMM_BASE + n, PDO_COMM_COB_ID)
        if not cob & PDO_COB_ID_INVALID:
            mapped, unpacker = _mapping(od, raw, objects.RPDO_MAP_BASE + n)
            kind = raw(objects.RPDO_COMM_BASE + n, PDO_COMM_TRANSMISSION_TYPE)
            setters = tuple(setter(index, sub) for index, sub in mapped)
            synchronous = kind <= TRANSMISSION_TYPE_SYNC_MAX
            cob_id = cob & COB_ID_11BIT_MASK
            rpdos[cob_id] = RpdoLayout(cob_id, synchronous, unpacker, mapped, setters)
    return PdoLayout(tuple(tpdos), rpdos)


def _mapping(
    od: ObjectDictionary, raw: RawReader, map_index: int
) -> tuple[tuple[tuple[int, int], ...], struct.Struct]:
    mapped = []
    codes = []
    for sub in range(1, raw(map_index, PDO_MAP_COUNT) + 1):
        entry = raw(map_index, sub)
        index, subindex, _ = mapping_entry_fields(entry)
        obj = od[index]
        var = obj if isinstance(obj, ODVariable) else obj[subindex]
        mapped.append((index, subindex))
        codes.append(_CODES[var.data_type or 0])
    return tuple(mapped), struct.Struct("<" + "".join(codes))


def is_pdo_parameter(index: int) -> bool:
    """``True`` for the PDO communication and mapping parameters of the drive's PDOs."""
    return any(
        first <= index < first + PDO_COUNT
        for first in (
            objects.RPDO_COMM_BASE,
            objects.RPDO_MAP_BASE,
            objects.TPDO_COMM_BASE,
            objects.TPDO_MAP_BASE,
        )
    )


def check_pdo_write(
    od: ObjectDictionary, raw: RawReader, index: int, subindex: int, value: int
) -> None:
    """Refuse a write to a PDO parameter that CiA 301 does not allow.

    COB-ID bits 0–28 change only while the PDO is invalid (bit 31 set), 29-bit ids (bit 29) are
    not supported; TPDOs take transmission types 0–240, RPDOs also 254/255. The mapping changes
    only by the standard sequence: PDO invalid, sub-index 0 = 0, entries, sub-index 0 = n, PDO
    valid.

    :param od: the drive's object dictionary.
    :param raw: current value of a parameter, ``raw(index, subindex)``.
    :param index: object index written (a PDO parameter, see :func:`is_pdo_parameter`).
    :param subindex: sub-index written.
    :param value: the value to write.
    :raises SdoAbortedError: 0x06090030 (invalid value), 0x08000022 (not in this PDO state),
        0x06040041 (object not mappable), 0x06040042 (more than 64 bits mapped).
    """
    is_tpdo = index >= objects.TPDO_COMM_BASE
    comm_first = objects.TPDO_COMM_BASE if is_tpdo else objects.RPDO_COMM_BASE
    map_first = objects.TPDO_MAP_BASE if is_tpdo else objects.RPDO_MAP_BASE
    if index < map_first:  # communication parameter
        if subindex == PDO_COMM_COB_ID:
            current = raw(index, PDO_COMM_COB_ID)
            if value & COB_ID_EXTENDED:
                raise SdoAbortedError(ABORT_INVALID_VALUE)
            both_valid = not current & PDO_COB_ID_INVALID and not value & PDO_COB_ID_INVALID
            if both_valid and (current ^ value) & PDO_COB_ID_MASK:
                raise SdoAbortedError(ABORT_INVALID_VALUE)
            if not value & PDO_COB_ID_INVALID:
                map_index = index - comm_first + map_first
                _check_mapping(od, raw, map_index, raw(map_index, PDO_MAP_COUNT), is_tpdo)
        elif subindex == PDO_COMM_TRANSMISSION_TYPE and not (
            value <= TRANSMISSION_TYPE_SYNC_MAX
            or (not is_tpdo and value >= TRANSMISSION_TYPE_EVENT_MIN)
        ):
            raise SdoAbortedError(ABORT_INVALID_VALUE)
        return
    if not raw(index - map_first + comm_first, PDO_COMM_COB_ID) & PDO_COB_ID_INVALID:
        raise SdoAbortedError(ABORT_APPLICATION_DEVICE_STATE)
    if subindex == PDO_MAP_COUNT:
        _check_mapping(od, raw, index, value, is_tpdo)
    else:
        if raw(index, PDO_MAP_COUNT) != 0:
            raise SdoAbortedError(ABORT_APPLICATION_DEVICE_STATE)
        if value:
            _check_entry(od, value, is_tpdo)


def _check_mapping(
    od: ObjectDictionary, raw: RawReader, map_index: int, count: int, is_tpdo: bool
) -> None:
    bits = sum(_check_entry(od, raw(map_index, sub), is_tpdo) for sub in range(1, count + 1))
    if bits > 64:
        raise SdoAbortedError(ABORT_PDO_LENGTH_EXCEEDED)


def _check_entry(od: ObjectDictionary, entry: int, is_tpdo: bool) -> int:
    index, subindex, length = mapping_entry_fields(entry)
    try:
        obj = od[index]
        var = obj if isinstance(obj, ODVariable) else obj[subindex]
    except KeyError:
        raise SdoAbortedError(ABORT_PDO_CANNOT_MAP) from None
    usable = var.readable if is_tpdo else var.writable
    if not var.pdo_mappable or not usable or not packable(var) or len(var) != length:
        raise SdoAbortedError(ABORT_PDO_CANNOT_MAP)
    return length
