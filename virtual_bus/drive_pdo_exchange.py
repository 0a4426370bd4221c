"""The simulated drive's PDOs at run time: TPDOs packed on SYNC, RPDOs taken in.

The layout is compiled from the PDO parameters in the object dictionary
(:func:`~virtual_bus.drive_pdo.compile_layout`) whenever one was written, before the next PDO
frame; each mapped object is bound to the drive's value of it (a live object of the
application, read straight from its attribute; another object through its SDO reader or the
stored value) and, in an RPDO, to the setter an SDO write of it would use. Synchronous RPDOs
(transmission type 0–240) take effect at the next SYNC, the others at once.
"""

from __future__ import annotations

import functools
import operator
from collections.abc import Callable

from canopen.sdo import SdoAbortedError

from virtual_bus.drive_application import LIVE_ATTRIBUTES
from virtual_bus.drive_dictionary import DriveDictionary, Reader, Writer
from virtual_bus.drive_pdo import PdoLayout, RpdoLayout, compile_layout


class PdoExchange:
    """The enabled PDOs of one drive and the RPDO waiting for the next SYNC. RT-safe.

    :param dictionary: the drive's object dictionary (the PDO parameters, stored values).
    :param live: the object whose attributes :data:`LIVE_ATTRIBUTES` names (the application).
    :param transmit: sends ``(can_id, data)`` on the drive's port.
    """

    def __init__(
        self,
        dictionary: DriveDictionary,
        live: object,
        transmit: Callable[[int, bytes], None],
    ) -> None:
        self._dictionary = dictionary
        self._live = live
        self._transmit = transmit
        self._readers: dict[int, Reader] = {}
        self._setters: dict[int, Callable[[int], None]] = {}
        self._writers: dict[int, Writer] = {}
        self._layout = PdoLayout(())
        self._dirty = True
        self._pending: tuple[RpdoLayout, bytes] | None = None

    def bind(
        self,
        readers: dict[int, Reader],
        setters: dict[int, Callable[[int], None]],
        writers: dict[int, Writer],
    ) -> None:
        """The drive's handlers of its objects, by index (as for SDO).

        :param readers: ``reader(subindex)`` of objects the drive keeps itself.
        :param setters: ``setter(value)`` of objects without sub-indices the drive acts on.
        :param writers: ``writer(subindex, value)`` of the other objects it acts on.
        """
        self._readers = readers
        self._setters = setters
        self._writers = writers

    def invalidate(self) -> None:
        """A PDO parameter was written: compile the layout again before the next PDO."""
        self._dirty = True

    def recompile(self) -> None:
        """Compile the layout now."""
        dictionary = self._dictionary
        self._layout = compile_layout(
            dictionary.od, dictionary.raw, self._tpdo_values, self._value_setter
        )
        self._dirty = False

    def rpdo(self, can_id: int) -> RpdoLayout | None:
        """The enabled RPDO with COB-ID ``can_id``, if any."""
        if self._dirty:
            self.recompile()
        return self._layout.rpdos.get(can_id)

    def send_tpdos(self) -> None:
        """Send the TPDOs whose turn this SYNC is."""
        if self._dirty:
            self.recompile()
        transmit = self._transmit
        for tpdo in self._layout.tpdos:
            data = tpdo.pack_on_sync()
            if data is not None:
                transmit(tpdo.cob_id, data)

    def receive(self, rpdo: RpdoLayout, data: bytearray) -> bool:
        """Take an RPDO frame (of at least ``rpdo.size`` bytes): kept for the next SYNC, or
        applied at once.

        :returns: ``True`` when it was applied at once (transmission type 254/255).
        """
        if rpdo.synchronous:
            self._pending = (rpdo, bytes(data))
            return False
        apply_rpdo(rpdo, bytes(data))
        return True

    def apply_pending(self) -> bool:
        """At SYNC: apply the RPDO received since the last one; ``True`` if there was one."""
        pending = self._pending
        if pending is None:
            return False
        self._pending = None
        apply_rpdo(*pending)
        return True

    def drop_pending(self) -> None:
        """Forget the RPDO waiting for SYNC (the NMT state changed, or a reset)."""
        self._pending = None

    def _tpdo_values(self, mapped: tuple[tuple[int, int], ...]) -> Callable[[], tuple[int, ...]]:
        """A getter of the objects' current values, in order, for packing them into a TPDO.

        A mapping of live objects only (the usual one) reads them with one ``attrgetter``.
        """
        names = [LIVE_ATTRIBUTES[index] for index, _ in mapped if index in LIVE_ATTRIBUTES]
        if len(names) > 1 and len(names) == len(mapped):
            return functools.partial(operator.attrgetter(*names), self._live)
        getters = tuple(self._value_getter(index, sub) for index, sub in mapped)
        return lambda: tuple([get() for get in getters])

    def _value_getter(self, index: int, subindex: int) -> Callable[[], int]:
        """A getter of the object's current value, for packing it into a TPDO."""
        attribute = LIVE_ATTRIBUTES.get(index)
        if attribute is not None:  # position: the SYNC sample, not a fresh one
            return functools.partial(getattr, self._live, attribute)
        reader = self._readers.get(index)
        if reader is not None:
            return lambda: int(reader(subindex) or 0)
        raw = self._dictionary.raw
        return lambda: raw(index, subindex)

    def _value_setter(self, index: int, subindex: int) -> Callable[[int], None]:
        """A setter for a value received in an RPDO (same checks as an SDO write)."""
        setter = self._setters.get(index)
        if setter is not None:
            return setter
        writer = self._writers.get(index)
        if writer is not None:
            return lambda value: writer(subindex, value)
        return self._dictionary.store(index, subindex)


def apply_rpdo(rpdo: RpdoLayout, data: bytes) -> None:
    """Hand the values of an RPDO to the mapped objects' setters."""
    for setter, value in zip(rpdo.setters, rpdo.unpack(data), strict=True):
        try:
            setter(value)
        except SdoAbortedError:
            continue  # a value the drive refuses is ignored, as over SDO it is refused
