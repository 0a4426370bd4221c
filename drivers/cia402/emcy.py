"""EMCY frames, decoded on the host (the codes, names and layout: :mod:`cia402.emcy`)."""

from __future__ import annotations

from dataclasses import dataclass

from cia402.emcy import EMCY_FRAME, error_code_name, is_reset_code
from drivers.errors import FrameError


@dataclass(frozen=True)
class Emcy:
    """One decoded EMCY frame.

    :param node: node id that sent it (COB-ID − 0x80).
    :param code: 16-bit emergency error code.
    :param register: error register (0x1001) at the time of the error.
    :param vendor: the five manufacturer-specific bytes.
    """

    node: int
    code: int
    register: int
    vendor: bytes

    @property
    def name(self) -> str:
        """Name of :attr:`code` (see :func:`error_code_name`)."""
        return error_code_name(self.code)

    @property
    def is_reset(self) -> bool:
        """True for 'error reset or no error' (codes 0x00xx): the drive cleared its errors."""
        return is_reset_code(self.code)

    def describe(self) -> str:
        """One line for an event, e.g. ``EMCY 0x2310 continuous over-current (register 0x03)``."""
        return f"EMCY 0x{self.code:04X} {self.name} (register 0x{self.register:02X})"


def decode_emcy(node: int, data: bytes | bytearray) -> Emcy:
    """Decode the data of an EMCY frame.

    :param node: node id the frame came from.
    :param data: the frame's data, exactly 8 bytes.
    :raises FrameError: when the data is not 8 bytes long.
    """
    if len(data) != EMCY_FRAME.size:
        raise FrameError(f"node {node}: EMCY of {len(data)} bytes, expected {EMCY_FRAME.size}")
    code, register, vendor = EMCY_FRAME.unpack(data)
    return Emcy(node, code, register, vendor)
