"""The built-in object dictionary: the objects this driver touches, for ``canopen``.

Used for the ``canopen.RemoteNode`` when no vendor EDS is configured
(``DriveSettings.eds_path``). It is built in code from :mod:`cia402.objects`
so that every index and type is named once; no EDS file ships with the package.
"""

from __future__ import annotations

from typing import Final

from canopen import objectdictionary as od

from cia402 import objects
from cia402.objects import ODVar

#: ``struct`` format → CiA 301 data type code (canopen's datatypes use the same codes).
_DATA_TYPES: Final = {fmt: code for code, fmt in objects.INTEGER_FORMATS.items()}

_MAPPING_SLOTS: Final = 8


def _variable(var: ODVar, access: str = "rw", pdo_mappable: bool = False) -> od.ODVariable:
    entry = od.ODVariable(var.name, var.index, var.subindex)
    entry.data_type = _DATA_TYPES[var.fmt]
    entry.access_type = access
    entry.pdo_mappable = pdo_mappable
    return entry


def _member(name: str, index: int, subindex: int, fmt: str, access: str = "rw") -> od.ODVariable:
    return _variable(ODVar(index, subindex, fmt, name), access)


def _pdo_communication(index: int, name: str) -> od.ODRecord:
    record = od.ODRecord(name, index)
    record.add_member(_member("highest sub-index supported", index, 0, "<B", "ro"))
    record.add_member(_member("COB-ID", index, objects.PDO_COMM_COB_ID, "<I"))
    record.add_member(_member("transmission type", index, objects.PDO_COMM_TRANSMISSION_TYPE, "<B"))
    return record


def _pdo_mapping(index: int, name: str) -> od.ODRecord:
    record = od.ODRecord(name, index)
    record.add_member(_member("number of mapped objects", index, objects.PDO_MAP_COUNT, "<B"))
    for slot in range(1, _MAPPING_SLOTS + 1):
        record.add_member(_member(f"mapped object {slot}", index, slot, "<I"))
    return record


def builtin_dictionary() -> od.ObjectDictionary:
    """A fresh object dictionary with the CiA 301/402 objects the driver uses.

    :returns: a new ``canopen.ObjectDictionary`` (the caller may own and modify it).
    """
    dictionary = od.ObjectDictionary()
    dictionary.add_object(_variable(objects.DEVICE_TYPE, "ro"))
    dictionary.add_object(_variable(objects.ERROR_REGISTER, "ro"))
    dictionary.add_object(_variable(objects.HEARTBEAT_PRODUCER))
    for number in (1, 2):
        dictionary.add_object(
            _pdo_communication(objects.RPDO_COMM_BASE + number - 1, f"RPDO{number} communication")
        )
        dictionary.add_object(
            _pdo_mapping(objects.RPDO_MAP_BASE + number - 1, f"RPDO{number} mapping")
        )
        dictionary.add_object(
            _pdo_communication(objects.TPDO_COMM_BASE + number - 1, f"TPDO{number} communication")
        )
        dictionary.add_object(
            _pdo_mapping(objects.TPDO_MAP_BASE + number - 1, f"TPDO{number} mapping")
        )
    dictionary.add_object(_variable(objects.CONTROLWORD, "rw", pdo_mappable=True))
    dictionary.add_object(_variable(objects.STATUSWORD, "ro", pdo_mappable=True))
    dictionary.add_object(_variable(objects.MODES_OF_OPERATION))
    dictionary.add_object(_variable(objects.MODES_OF_OPERATION_DISPLAY, "ro"))
    dictionary.add_object(_variable(objects.POSITION_ACTUAL, "ro", pdo_mappable=True))
    dictionary.add_object(_variable(objects.VELOCITY_ACTUAL, "ro", pdo_mappable=True))
    dictionary.add_object(_variable(objects.TARGET_TORQUE, "rw", pdo_mappable=True))
    dictionary.add_object(_variable(objects.MAX_TORQUE))
    dictionary.add_object(_variable(objects.RATED_TORQUE))
    dictionary.add_object(_variable(objects.TORQUE_ACTUAL, "ro", pdo_mappable=True))
    interpolation = od.ODRecord(
        "interpolation time period", objects.INTERPOLATION_PERIOD_VALUE.index
    )
    interpolation.add_member(
        _member("highest sub-index supported", interpolation.index, 0, "<B", "ro")
    )
    interpolation.add_member(_variable(objects.INTERPOLATION_PERIOD_VALUE))
    interpolation.add_member(_variable(objects.INTERPOLATION_PERIOD_INDEX))
    dictionary.add_object(interpolation)
    dictionary.add_object(_variable(objects.SUPPORTED_DRIVE_MODES, "ro"))
    return dictionary
