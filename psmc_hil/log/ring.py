"""A bounded single-producer, single-consumer byte ring in shared memory (the log's hand-off
from the loop's process to the writer's).

Layout of the mapping (little-endian, every word an aligned u64):

- words 0-15, written by the producer only: ``HEAD`` (bytes ever put), ``HEAD_COUNT``
  (entries ever put), then :data:`PRODUCER_WORDS` free for the user (counters, flags);
- words 16-63, written by the consumer only: ``TAIL`` (bytes ever released),
  ``TAIL_COUNT`` (entries ever released), then :data:`CONSUMER_WORDS` free for the user;
- from byte 512: the data area, ``capacity`` bytes. An entry is a 16-byte head
  (``u32`` data length, ``u16`` kind, ``u16`` channel, ``u64`` time) and the data, padded to
  16 bytes; an entry never wraps: when it does not fit before the end, a head of kind
  :data:`KIND_WRAP` fills the rest and the entry starts at 0.

The ring is full when ``HEAD - TAIL`` plus the entry exceeds ``capacity`` or when it holds
``max_entries`` entries; the producer then returns False and the caller decides (drop or wait).

Memory ordering (what the code relies on). Each side writes only its own words; positions
only grow (u64 never wraps in practice). The producer copies the entry into the data area,
then stores ``HEAD_COUNT`` and ``HEAD``; the consumer loads ``HEAD``, then reads the entry,
and stores ``TAIL`` only once it has copied the entry's bytes out, after which the producer
may overwrite them. That is correct when (1) the stores of one process become visible to
the other in program order and a load is not reordered before an earlier load, and (2) an
aligned 8-byte store is never seen half done. x86-64 (TSO) gives both in hardware: stores
are not reordered with other stores, loads not with other loads, and aligned 8-byte accesses
are atomic. On the Python side the copy (``memoryview`` slice assignment, a ``memcpy``) and
the index store (a ``memoryview`` item assignment of format ``Q``, one aligned 8-byte store)
are separate C calls in separate bytecodes, so the C compiler cannot reorder them either.
No lock and no system call are involved: neither side can stall the other, and the two
processes share no GIL. On a weakly ordered CPU (aarch64, POWER) (1) is not guaranteed
without fences, which pure Python cannot issue; there the consumer's check of every head
(:class:`RingCorrupt`) turns a torn entry into an error instead of a silent bad record.
"""

from __future__ import annotations

import collections
import contextlib
import mmap
import os
import secrets
import struct
import tempfile
from typing import Final

#: Entry kind of the filler before the end of the data area.
KIND_WRAP: Final = 0xFFFF
_ENTRY = struct.Struct("<IHHQ")
_ENTRY_SIZE: Final = _ENTRY.size  # 16
_HEADER_BYTES: Final = 512
_HEAD, _HEAD_COUNT = 0, 1
_TAIL, _TAIL_COUNT = 16, 17
#: Producer-owned words free for the user: indexes into :attr:`RingProducer.words`.
PRODUCER_WORDS: Final = range(2, 16)
#: Consumer-owned words free for the user: indexes into :attr:`RingConsumer.words`.
CONSUMER_WORDS: Final = range(18, 64)


class RingCorrupt(Exception):
    """An entry head that the producer cannot have written (module docstring)."""


def _padded(n: int) -> int:
    return (n + _ENTRY_SIZE + 15) & ~15


def _shm_dir() -> str:
    return "/dev/shm" if os.path.isdir("/dev/shm") else tempfile.gettempdir()


class RingMap:
    """The mapped ring file, its word view and its data view (:func:`open_ring`)."""

    def __init__(self, fd: int, capacity: int) -> None:
        self.capacity = capacity
        self._mm = mmap.mmap(fd, _HEADER_BYTES + capacity)
        self._view = memoryview(self._mm)
        #: Every header word (``words[i]`` reads or stores word i).
        self.words = self._view[:_HEADER_BYTES].cast("Q")
        #: The data area.
        self.data = self._view[_HEADER_BYTES:]

    def close(self) -> None:
        """Unmap (after the views are released). Idempotent."""
        self.words.release()
        self.data.release()
        self._view.release()
        self._mm.close()


def _file_size_limit() -> int | None:
    try:
        import resource
    except ImportError:  # not Unix
        return None
    soft = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    return None if soft == resource.RLIM_INFINITY else soft


def create(capacity: int) -> tuple[str, int]:
    """A new zeroed ring file of ``capacity`` data bytes (a multiple of 16, rounded up; less
    under an ``RLIMIT_FSIZE`` that would refuse it, which bounds every file, this one too);
    returns its path and its capacity. The caller removes it (:func:`unlink`).

    :raises OSError: the file cannot be created or sized.
    """
    limit = _file_size_limit()
    if limit is not None:
        capacity = min(capacity, limit - _HEADER_BYTES)
    capacity = max(capacity, 4 * _ENTRY_SIZE) & ~15
    path = os.path.join(_shm_dir(), f"psmc-hil-log-{os.getpid()}-{secrets.token_hex(6)}")
    fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_RDWR, 0o600)
    try:
        os.ftruncate(fd, _HEADER_BYTES + capacity)
    except OSError:
        os.close(fd)
        unlink(path)
        raise
    os.close(fd)
    return path, capacity


def unlink(path: str) -> None:
    """Remove the ring's file (the mappings stay valid). Never raises."""
    with contextlib.suppress(OSError):
        os.unlink(path)


def open_ring(path: str, capacity: int) -> RingMap:
    """Map the ring file at ``path`` (of ``capacity`` data bytes).

    :raises OSError: it cannot be opened or mapped.
    """
    fd = os.open(path, os.O_RDWR)
    try:
        return RingMap(fd, capacity)
    finally:
        os.close(fd)


class RingProducer:
    """The putting side. Not thread-safe: one thread puts at a time (the caller's lock).

    :param ring: the mapped ring (:func:`open_ring`).
    :param max_entries: entries the ring holds at most.
    """

    def __init__(self, ring: RingMap, max_entries: int) -> None:
        self._map = ring
        self._cap = ring.capacity
        self._max = max_entries
        self._head = 0
        self._count = 0
        self._data = self._map.data
        #: The header words; the producer stores only :data:`PRODUCER_WORDS`.
        self.words = self._map.words

    def try_put(self, kind: int, channel: int, t_ns: int, data: bytes) -> bool:
        """Copy one entry in and publish it; False (nothing written) when the ring is full.
        RT-safe: no lock, no system call, no allocation beyond the slice view.

        :raises ValueError: the entry could never fit (larger than the ring).
        """
        n = len(data)
        need = _padded(n)
        cap = self._cap
        if need > cap:
            raise ValueError(f"a log entry of {n} bytes does not fit a ring of {cap}")
        words = self.words
        if self._count - words[_TAIL_COUNT] >= self._max:
            return False
        head = self._head
        used = head - words[_TAIL]
        pos = head % cap
        gap = cap - pos
        if gap < need:
            if used + gap + need > cap:
                return False
            _ENTRY.pack_into(self._data, pos, 0, KIND_WRAP, 0, 0)
            head += gap
            pos = 0
        elif used + need > cap:
            return False
        _ENTRY.pack_into(self._data, pos, n, kind, channel, t_ns)
        self._data[pos + _ENTRY_SIZE : pos + _ENTRY_SIZE + n] = data
        self._head = head + need
        self._count += 1
        words[_HEAD_COUNT] = self._count
        words[_HEAD] = self._head  # last: publishes the entry
        return True

    @property
    def pending(self) -> int:
        """Entries put and not yet released by the consumer. RT-safe."""
        return self._count - self.words[_TAIL_COUNT]

    def leftovers(self) -> list[tuple[int, int]]:
        """``(kind, channel)`` of every entry the consumer has not released; only once the
        consumer has stopped for good (it takes them)."""
        consumer = RingConsumer(self._map)
        left = []
        with contextlib.suppress(RingCorrupt):
            while (entry := consumer.take()) is not None:
                left.append((entry[0], entry[1]))
        return left


class RingConsumer:
    """The taking side: :meth:`take` entries, then :meth:`release` them (one thread). It
    starts where the last consumer of the ring released.

    :param ring: the mapped ring (:func:`open_ring`).
    """

    def __init__(self, ring: RingMap) -> None:
        self._map = ring
        self._cap = ring.capacity
        self._data = ring.data
        #: The header words; the consumer stores only :data:`CONSUMER_WORDS`.
        self.words = ring.words
        self._tail = self.words[_TAIL]
        self._count = self.words[_TAIL_COUNT]

    def take(self) -> tuple[int, int, int, bytes] | None:
        """The next entry ``(kind, channel, t_ns, data)``, or None when the ring is empty.
        It stays in the ring (its bytes copied out) until :meth:`release`.

        :raises RingCorrupt: a head the producer cannot have written.
        """
        tail = self._tail
        head = self.words[_HEAD]
        if tail == head:
            return None
        cap = self._cap
        pos = tail % cap
        n, kind, channel, t_ns = _ENTRY.unpack_from(self._data, pos)
        if kind == KIND_WRAP:
            tail += cap - pos
            pos = 0
            if tail == head:
                raise RingCorrupt("a wrap marker with no entry after it")
            n, kind, channel, t_ns = _ENTRY.unpack_from(self._data, 0)
        need = _padded(n)
        if kind == KIND_WRAP or pos + need > cap or tail + need > head:
            raise RingCorrupt(f"entry head at {tail} (length {n}, kind {kind}) is not valid")
        data = bytes(self._data[pos + _ENTRY_SIZE : pos + _ENTRY_SIZE + n])
        self._tail = tail + need
        self._count += 1
        return kind, channel, t_ns, data

    def release(self) -> None:
        """Hand the space of every entry taken so far back to the producer."""
        self.words[_TAIL_COUNT] = self._count
        self.words[_TAIL] = self._tail

    @property
    def empty(self) -> bool:
        """Nothing left to take (as of now)."""
        return self._tail == self.words[_HEAD]


class LocalQueue:
    """The ring's two sides for a writer in a thread of the same process: the entries go
    through a deque (a put and a take cost 0.08 µs against the shared ring's 1.4 µs), the
    control words stay in the mapped ring's header, so both kinds of writer see the same words.
    One producer and one consumer thread (deque appends and pops are atomic in CPython).

    :param ring: the mapped ring, for its words only. :param max_entries: entries it holds.
    """

    def __init__(self, ring: RingMap, max_entries: int) -> None:
        self._entries: collections.deque[tuple[int, int, int, bytes]] = collections.deque()
        self._max = max_entries
        self._put = 0
        self._taken = 0
        self._released = 0
        #: The header words, as :class:`RingProducer` and :class:`RingConsumer` have them.
        self.words = ring.words

    def try_put(self, kind: int, channel: int, t_ns: int, data: bytes) -> bool:
        """Queue one entry (``data`` is kept, not copied: the encoders return new bytes);
        False when ``max_entries`` are pending."""
        if self._put - self._released >= self._max:
            return False
        self._entries.append((kind, channel, t_ns, data))
        self._put += 1
        return True

    @property
    def pending(self) -> int:
        """Entries put and not yet released by the consumer."""
        return self._put - self._released

    def leftovers(self) -> list[tuple[int, int]]:
        """``(kind, channel)`` of every entry not taken; once the consumer has stopped."""
        return [(entry[0], entry[1]) for entry in self._entries]

    def take(self) -> tuple[int, int, int, bytes] | None:
        """The next entry, or None when there is none."""
        if not self._entries:
            return None
        self._taken += 1
        return self._entries.popleft()

    def release(self) -> None:
        """Count every entry taken so far as handled (the producer may fill their places)."""
        self._released = self._taken

    @property
    def empty(self) -> bool:
        """Nothing left to take (as of now)."""
        return not self._entries
