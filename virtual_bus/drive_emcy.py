"""The simulated drive's EMCY producer (CiA 301 §7.2.7) and its error history (0x1003).

A fault of the drive is one EMCY frame on the COB-ID of 0x1014 with the error code and the
error register 0x1001, and an entry at the top of the pre-defined error field 0x1003; a fault
reset sends the 'error reset' code 0x0000. Never in NMT *stopped*, nor with 0x1014 bit 31 set.
"""

from __future__ import annotations

from collections.abc import Callable

from canopen.sdo import SdoAbortedError
from canopen.sdo.constants import ABORT_INVALID_VALUE

from cia402 import objects
from cia402.emcy import EMCY_FRAME

_VENDOR_ZERO = bytes(5)
_HISTORY = 4  # sub-indices 1–4 of 0x1003 in the EDS
_STOPPED = int(objects.NmtState.STOPPED)


class EmcyProducer:
    """EMCY frames and the error history of one drive.

    :param transmit: sends ``(can_id, data)`` on the drive's port.
    :param raw: ``raw(index, subindex)`` of the drive's object dictionary (0x1014).
    :param nmt_state: the drive's NMT state now.
    """

    def __init__(
        self,
        transmit: Callable[[int, bytes], None],
        raw: Callable[[int, int], int],
        nmt_state: Callable[[], int],
    ) -> None:
        self._transmit = transmit
        self._raw = raw
        self._nmt_state = nmt_state
        self.history: list[int] = []

    def send(self, code: int, register: int) -> None:
        """One EMCY frame with ``code`` and the error register ``register``."""
        cob = self._raw(objects.COB_ID_EMCY.index, 0)
        if self._nmt_state() == _STOPPED or cob & objects.EMCY_COB_ID_INVALID:
            return
        self._transmit(
            cob & objects.COB_ID_11BIT_MASK, EMCY_FRAME.pack(code, register, _VENDOR_ZERO)
        )

    def record(self, code: int) -> None:
        """Put ``code`` at the top of the error history (the oldest entry falls off)."""
        self.history.insert(0, code)
        del self.history[_HISTORY:]

    def read_history(self, subindex: int) -> int:
        """0x1003: sub-index 0 the number of errors, 1… the codes, newest first."""
        if subindex == 0:
            return len(self.history)
        return self.history[subindex - 1] if subindex <= len(self.history) else 0

    def write_history(self, subindex: int, value: int) -> None:
        """0x1003:00 = 0 clears the history; any other write is refused.

        :raises SdoAbortedError: 0x06090030 (invalid value).
        """
        if subindex != 0 or value != 0:
            raise SdoAbortedError(ABORT_INVALID_VALUE)
        self.history.clear()
