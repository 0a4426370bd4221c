"""The simulated drive's PDOs at run time: TPDOs packed on SYNC, RPDOs taken in.

The layout is compiled from the PDO parameters in the object dictionary
(:func:`~virtual_bus.drive_pdo.compile_layout`) whenever one was written, before the next PDO
frame. Synchronous RPDOs (transmission type 0–240) take effect at the next SYNC, the others at
once.
"""

from __future__ import annotations

from collections.abc import Callable

from canopen.sdo import SdoAbortedError

from virtual_bus.drive_pdo import PdoLayout, RpdoLayout


class PdoExchange:
    """The enabled PDOs of one drive and the RPDO waiting for the next SYNC. RT-safe.

    :param compile_layout: compiles the layout from the current PDO parameters.
    :param transmit: sends ``(can_id, data)`` on the drive's port.
    """

    def __init__(
        self,
        compile_layout: Callable[[], PdoLayout],
        transmit: Callable[[int, bytes], None],
    ) -> None:
        self._compile = compile_layout
        self._transmit = transmit
        self._layout = PdoLayout(())
        self._dirty = True
        self._pending: tuple[RpdoLayout, bytes] | None = None

    def invalidate(self) -> None:
        """A PDO parameter was written: compile the layout again before the next PDO."""
        self._dirty = True

    def recompile(self) -> None:
        """Compile the layout now."""
        self._layout = self._compile()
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


def apply_rpdo(rpdo: RpdoLayout, data: bytes) -> None:
    """Hand the values of an RPDO to the mapped objects' setters."""
    for setter, value in zip(rpdo.setters, rpdo.unpack(data), strict=True):
        try:
            setter(value)
        except SdoAbortedError:
            continue  # a value the drive refuses is ignored, as over SDO it is refused
