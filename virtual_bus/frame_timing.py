"""How long a CAN 2.0 frame occupies the bus: its real bits, stuffing and CRC-15, or the worst case.

:func:`exact_frame_bits` counts SOF..CRC with the stuff bits the frame's actual bits need (the
CRC-15 computed for real), plus the fixed trailer; :class:`ExactTiming` is the per-frame path of
the bus model (cached header digests). :func:`worst_frame_bits` is the classic 55 + 10n bound.
:func:`arbitration_key` orders frames as bitwise arbitration does.
"""

from __future__ import annotations

from typing import Final

from cia402.frames import DATA_BYTE_BITS, EXTENDED_FRAME_BITS, STANDARD_FRAME_BITS

# Bits after the CRC sequence: CRC delimiter 1, ACK slot 1, ACK delimiter 1, EOF 7, IFS 3.
_TRAILER_BITS: Final = 13
# An error flag (6) plus the error delimiter (8), after the frame that was destroyed.
ERROR_FRAME_BITS: Final = 14
_CRC15_POLY: Final = 0x4599


def _crc15_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 7
        for _ in range(8):
            crc = ((crc << 1) ^ _CRC15_POLY) if crc & 0x4000 else crc << 1
        table.append(crc & 0x7FFF)
    return tuple(table)


_CRC15_TABLE: Final = _crc15_table()


def _stuff_table(width: int) -> tuple[int, ...]:
    """Stuffing automaton over ``width``-bit chunks: ``[state | chunk]`` = stuffs << 16 | state.

    A state is ``(last wire bit v, run length c of v)``, c in 0..4, stored as ``(v*5 + c) << 8``.
    """
    table = [0] * (10 * 256)
    for v0 in (0, 1):
        for c0 in range(5):
            state = (v0 * 5 + c0) << 8
            for chunk in range(1 << width):
                v, c, stuffs = v0, c0, 0
                for i in range(width - 1, -1, -1):
                    bit = (chunk >> i) & 1
                    if bit == v:
                        c += 1
                    else:
                        v, c = bit, 1
                    if c == 5:  # a complementary stuff bit, which starts the next run
                        stuffs += 1
                        v, c = 1 - v, 1
                table[state | chunk] = stuffs << 16 | (v * 5 + c) << 8
    return tuple(table)


_STUFF8: Final = _stuff_table(8)
_STUFF7: Final = _stuff_table(7)
_STUFF_START: Final = (1 * 5 + 0) << 8  # nothing on the wire yet


def crc15(value: int, nbits: int) -> int:
    """CAN CRC-15 (polynomial 0x4599, initial value 0) of the ``nbits`` low bits of ``value``.

    Leading zero bits do not change a CRC with initial value 0, so the bit string is padded on
    the left to whole bytes and run through a byte table.

    :param value: the bits SOF..end of data, most significant bit first.
    :param nbits: how many bits of ``value`` are part of the stream.
    :return: the 15-bit CRC.
    """
    crc = 0
    table = _CRC15_TABLE
    for byte in value.to_bytes((nbits + 7) // 8, "big"):
        crc = ((crc << 8) & 0x7FFF) ^ table[((crc >> 7) ^ byte) & 0xFF]
    return crc


def stuff_bit_count(value: int, nbits: int) -> int:
    """Number of stuff bits CAN inserts into the ``nbits`` low bits of ``value`` (SOF..CRC).

    After five equal consecutive bits a complementary bit is inserted, and that stuff bit counts
    towards the next run. The stream is padded on the left with alternating bits ending in 1
    (they stuff nothing, and the first real bit is compared against a fresh state).

    :param value: the unstuffed bits, most significant first.
    :param nbits: stream length.
    :return: the number of inserted stuff bits.
    """
    return _stuff_run(value, nbits)[0]


def _stuff_run(value: int, nbits: int) -> tuple[int, int]:
    """``(stuff bits, automaton state)`` after the ``nbits`` low bits of ``value``."""
    pad = (-nbits) % 8
    stream = (0x55 & ((1 << pad) - 1)) << nbits | value
    table = _STUFF8
    state = _STUFF_START
    count = 0
    for byte in stream.to_bytes((nbits + pad) // 8, "big"):
        entry = table[state | byte]
        count += entry >> 16
        state = entry & 0xFF00
    return count, state


def unstuffed_bits(arbitration_id: int, is_extended: bool, is_remote: bool, dlc: int,
                   data: bytes) -> tuple[int, int]:
    """The frame's bits SOF..end of data as an integer, and their count (CRC excluded).

    :param arbitration_id: 11-bit or 29-bit identifier.
    :param is_extended: 29-bit (CAN 2.0B) frame format.
    :param is_remote: remote frame (RTR recessive, no data field).
    :param dlc: data length code, 0..8.
    :param data: the data bytes (ignored for a remote frame).
    :return: ``(bits, count)``.
    """
    rtr = 1 if is_remote else 0
    if is_extended:
        # SOF, ID[28:18], SRR=1, IDE=1, ID[17:0], RTR, r1=0, r0=0, DLC[3:0]
        head = ((((arbitration_id >> 18) << 2 | 0b11) << 18 | (arbitration_id & 0x3FFFF)) << 3
                | rtr << 2) << 4 | dlc
        count = 1 + 11 + 2 + 18 + 3 + 4
    else:
        # SOF, ID[10:0], RTR, IDE=0, r0=0, DLC[3:0]
        head = (arbitration_id << 3 | rtr << 2) << 4 | dlc
        count = 1 + 11 + 3 + 4
    if is_remote or not data:
        return head, count
    return head << (8 * len(data)) | int.from_bytes(data, "big"), count + 8 * len(data)


HeaderState = tuple[int, int, int, int]


def header_state(arbitration_id: int, is_extended: bool, is_remote: bool, dlc: int
                 ) -> HeaderState:
    """SOF..DLC of a frame, digested: ``(bit count, CRC register, stuff bits, stuffing state)``.

    The same for every frame with this id and DLC, so :class:`ExactTiming` caches it and only
    the data bytes and the CRC are run per frame.
    """
    head, count = unstuffed_bits(arbitration_id, is_extended, is_remote, dlc, b"")
    stuffs, state = _stuff_run(head, count)
    return count, crc15(head, count), stuffs, state


def bits_after_header(header: HeaderState, data: bytes | bytearray) -> int:
    """Bit length of the frame whose SOF..DLC is ``header`` and whose data is ``data``."""
    count, crc, stuffs, state = header
    crc_table = _CRC15_TABLE
    stuff = _STUFF8
    for byte in data:
        crc = ((crc << 8) & 0x7FFF) ^ crc_table[((crc >> 7) ^ byte) & 0xFF]
        entry = stuff[state | byte]
        stuffs += entry >> 16
        state = entry & 0xFF00
    entry = _STUFF7[state | crc >> 8]  # the CRC sequence: its top 7 bits, then the low 8
    stuffs += entry >> 16
    stuffs += stuff[(entry & 0xFF00) | (crc & 0xFF)] >> 16
    return count + 8 * len(data) + 15 + stuffs + _TRAILER_BITS


def exact_frame_bits(arbitration_id: int, is_extended: bool, is_remote: bool, dlc: int,
                     data: bytes) -> int:
    """Bit length of a CAN 2.0 frame on the wire, stuffing counted from its real bits.

    SOF..CRC (the CRC-15 computed for real) with stuff bits, plus CRC delimiter, ACK, EOF and
    the 3-bit interframe space.

    :param data: data bytes on the wire (empty for a remote frame).
    :return: bit times the frame occupies the bus.
    """
    return bits_after_header(header_state(arbitration_id, is_extended, is_remote, dlc),
                             b"" if is_remote else data)


class ExactTiming:
    """:func:`exact_frame_bits` with a bounded cache of the header digests of recent ids: per
    frame only the data bytes and the CRC are run (a few hundred ns compiled; a cache of whole
    frames cost more on a hit than this on every frame, and PDO data changes every cycle).

    :param max_headers: header digests kept before the cache starts over.
    """

    def __init__(self, max_headers: int = 4096) -> None:
        self._headers: dict[int, HeaderState] = {}
        self._max = max_headers

    def bits(self, arbitration_id: int, is_extended: bool, is_remote: bool, dlc: int,
             data: bytes | bytearray) -> int:
        """Bit length of the frame (see :func:`exact_frame_bits`). RT-safe."""
        key = arbitration_id << 6 | (32 if is_extended else 0) | (16 if is_remote else 0) | dlc
        header = self._headers.get(key)
        if header is None:
            if len(self._headers) >= self._max:
                self._headers.clear()
            header = self._headers[key] = header_state(arbitration_id, is_extended, is_remote,
                                                       dlc)
        return bits_after_header(header, data)


def worst_frame_bits(is_extended: bool, is_remote: bool, nbytes: int) -> int:
    """Worst-case bit length: 55 + 10n (standard) or 80 + 10n (extended), IFS included
    (:mod:`cia402.frames`; written out here, the per-frame path of ``worst`` timing).

    :param nbytes: data bytes on the wire (0 for a remote frame).
    :return: bit times.
    """
    n = 0 if is_remote else nbytes
    return (EXTENDED_FRAME_BITS if is_extended else STANDARD_FRAME_BITS) + DATA_BYTE_BITS * n


def arbitration_key(arbitration_id: int, is_extended: bool, is_remote: bool) -> int:
    """The arbitration field as one integer: the lower key wins the bus.

    Standard: ID[10:0], RTR, IDE=0. Extended: ID[28:18], SRR=1, IDE=1, ID[17:0], RTR. So a
    standard frame beats an extended one with the same base id, and data beats remote.
    """
    rtr = 1 if is_remote else 0
    if is_extended:
        return ((arbitration_id >> 18) << 2 | 0b11) << 19 | (arbitration_id & 0x3FFFF) << 1 | rtr
    return (arbitration_id << 2 | rtr << 1) << 19
