"""Expedited SDO frames (CiA 301 §7.2.4.3): requests built and replies parsed, without a client.

The safe stop (:mod:`drivers.cia402.safe_stop`) runs one SDO exchange per node at a time but
all nodes at once, on the caller's clock; ``canopen``'s client blocks one node at a time on a
wall-clock queue, so the stop speaks the frames itself. Only expedited transfers (≤ 4 bytes,
every object the stop touches) are built here; bring-up keeps using ``canopen``.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Final

from cia402.objects import ODVar

#: command specifier bytes
_DOWNLOAD_REQUEST: Final = 0x23  #: initiate download, expedited, size indicated (| (4-n) << 2)
_DOWNLOAD_RESPONSE: Final = 0x60
_UPLOAD_REQUEST: Final = 0x40
_UPLOAD_RESPONSE: Final = 0x40  #: upper three bits of an initiate-upload response
_ABORT: Final = 0x80
_EXPEDITED: Final = 0x02
_SIZE_INDICATED: Final = 0x01
_HEAD: Final = struct.Struct("<BHB")


def download_request(var: ODVar, value: int) -> bytes:
    """The 8 data bytes of an expedited download of ``value`` to ``var``.

    :raises struct.error: when ``value`` does not fit ``var``'s format.
    """
    payload = struct.pack(var.fmt, value)
    command = _DOWNLOAD_REQUEST | (4 - len(payload)) << 2
    return _HEAD.pack(command, var.index, var.subindex) + payload.ljust(4, b"\x00")


def upload_request(var: ODVar) -> bytes:
    """The 8 data bytes of an upload request of ``var``."""
    return _HEAD.pack(_UPLOAD_REQUEST, var.index, var.subindex) + bytes(4)


@dataclass(frozen=True)
class Reply:
    """A server reply that matches a request.

    :param abort_code: the SDO abort code, or ``None`` for a confirmation.
    :param value: the uploaded value (uploads only), else ``None``.
    """

    abort_code: int | None
    value: int | None


def parse_reply(data: bytes | bytearray, var: ODVar, upload: bool) -> Reply | None:
    """The reply to a request for ``var`` carried in ``data``, or ``None`` when it is not one.

    A frame for another object, of the wrong length or with an unexpected command (a
    corrupted reply) is not a reply: the caller keeps waiting and retries on its timeout.
    """
    if len(data) != 8:
        return None
    command, index, subindex = _HEAD.unpack_from(data)
    if index != var.index or subindex != var.subindex:
        return None
    if command == _ABORT:
        return Reply(struct.unpack_from("<I", data, 4)[0], None)
    if not upload:
        return Reply(None, None) if command == _DOWNLOAD_RESPONSE else None
    if command & 0xE0 != _UPLOAD_RESPONSE or not command & _EXPEDITED:
        return None
    size = 4 - (command >> 2 & 0x03) if command & _SIZE_INDICATED else 4
    if size < var.size:
        return None
    value: int = struct.unpack_from(var.fmt, data, 4)[0]
    return Reply(None, value)
