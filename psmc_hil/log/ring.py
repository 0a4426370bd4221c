"""A bounded single-producer, single-consumer byte ring in shared memory (the log's hand-off
from the loop's process to the writer's).

The ring is an anonymous shared file (``memfd_create``; where there is none, a file in
``/dev/shm`` removed the moment it is created): it has no name that a killed process could
leave behind, and reaches the writer's process as a file descriptor (:func:`create`).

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
A put is one ``pack_into`` of the head and the data together (a struct per data length, kept);
a take returns a view of the entry's bytes in the ring, valid until :meth:`RingConsumer.release`.

Memory ordering (what the code relies on). Each side writes only its own words; positions
only grow (u64 never wraps in practice). The producer copies the entry into the data area,
then stores ``HEAD_COUNT`` and ``HEAD``; the consumer loads ``HEAD``, then reads the entry,
and stores ``TAIL`` only once it is done with the entry's bytes (:meth:`RingConsumer.release`:
after the writer copied out what it keeps), after which the producer may overwrite them. Each
side caches the other's position and loads it again only when the cached one says full (the
producer) or empty (the consumer): a stale position only understates the room or the entries.
That is correct when (1) the stores of one process become visible to the other in program order
and a load is not reordered before an earlier load, and (2) an aligned 8-byte store is never
seen half done. x86-64 (TSO) gives both in hardware: stores are not reordered with other
stores, loads not with other loads, and aligned 8-byte accesses are atomic. On the Python
side the copy (``Struct.pack_into``, a ``memcpy`` of the data) and the index store (a
``memoryview`` item assignment of format ``Q``, one aligned 8-byte store) are separate C
calls, so the C compiler cannot reorder them either.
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
_ENTRY_FORMAT: Final = "<IHHQ"
_ENTRY = struct.Struct(_ENTRY_FORMAT)
_ENTRY_SIZE: Final = _ENTRY.size  # 16
_HEADER_BYTES: Final = 512
_HEAD, _HEAD_COUNT = 0, 1
_TAIL, _TAIL_COUNT = 16, 17
#: Producer-owned words free for the user: indexes into :attr:`RingProducer.words`.
PRODUCER_WORDS: Final = range(2, 16)
#: Consumer-owned words free for the user: indexes into :attr:`RingConsumer.words`.
CONSUMER_WORDS: Final = range(18, 64)
#: Data lengths whose entry struct a producer keeps (the log's records have a few lengths).
_KEPT_STRUCTS: Final = 64


class RingCorrupt(Exception):
    """An entry head that the producer cannot have written (module docstring)."""


def _padded(n: int) -> int:
    return (n + _ENTRY_SIZE + 15) & ~15


def header_words() -> memoryview:
    """Header words in this process's memory (:class:`LocalQueue`: nothing to share)."""
    return memoryview(bytearray(_HEADER_BYTES)).cast("Q")


class RingMap:
    """The mapped ring, its word view and its data view (:func:`map_ring`)."""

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


def _anonymous_file() -> int:
    """A shared file without a name: a memfd, else a file in /dev/shm removed at once."""
    if hasattr(os, "memfd_create"):
        return os.memfd_create("psmc-hil-log", os.MFD_CLOEXEC)
    folder = "/dev/shm" if os.path.isdir("/dev/shm") else tempfile.gettempdir()
    path = os.path.join(folder, f"psmc-hil-log-{os.getpid()}-{secrets.token_hex(6)}")
    fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_RDWR, 0o600)
    with contextlib.suppress(OSError):
        os.unlink(path)
    return fd


def create(capacity: int) -> tuple[int, int]:
    """A new zeroed ring of ``capacity`` data bytes (a multiple of 16, rounded up; less
    under an ``RLIMIT_FSIZE`` that would refuse it, which bounds every file, this one too);
    returns its file descriptor (the caller closes it) and its capacity.

    :raises OSError: the file cannot be created or sized.
    """
    limit = _file_size_limit()
    if limit is not None:
        capacity = min(capacity, limit - _HEADER_BYTES)
    capacity = max(capacity, 4 * _ENTRY_SIZE) & ~15
    fd = _anonymous_file()
    try:
        os.ftruncate(fd, _HEADER_BYTES + capacity)
    except OSError:
        os.close(fd)
        raise
    return fd, capacity


def map_ring(fd: int, capacity: int) -> RingMap:
    """Map the ring of file descriptor ``fd`` (``capacity`` data bytes); ``fd`` stays open.

    :raises OSError: it cannot be mapped.
    """
    return RingMap(fd, capacity)


class RingProducer:
    """The putting side. Not thread-safe: one thread puts at a time (the caller's lock).

    :param ring: the mapped ring (:func:`map_ring`).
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
        self._tail = self.words[_TAIL]  # the consumer's positions, as last loaded
        self._tail_count = self.words[_TAIL_COUNT]
        self._structs: dict[int, struct.Struct] = {}

    def _struct(self, n: int) -> struct.Struct:
        """The struct of an entry of ``n`` data bytes: its head and its data."""
        packer = struct.Struct(f"{_ENTRY_FORMAT}{n}s")
        if len(self._structs) < _KEPT_STRUCTS:
            self._structs[n] = packer
        return packer

    def _full(self, end: int) -> bool:
        """No room up to position ``end`` or no free entry, as of the consumer's words now."""
        words = self.words
        self._tail_count = words[_TAIL_COUNT]
        self._tail = words[_TAIL]
        return self._count - self._tail_count >= self._max or end - self._tail > self._cap

    def try_put(self, kind: int, channel: int, t_ns: int, data: bytes) -> bool:
        """Copy one entry in and publish it; False (nothing written) when the ring is full.
        RT-safe: no lock, no system call; one ``pack_into`` (two where it wraps).

        :raises ValueError: the entry could never fit (larger than the ring).
        """
        n = len(data)
        need = (n + _ENTRY_SIZE + 15) & ~15
        cap = self._cap
        if need > cap:
            raise ValueError(f"a log entry of {n} bytes does not fit a ring of {cap}")
        head = self._head
        pos = head % cap
        gap = cap - pos
        end = head + need if gap >= need else head + gap + need
        if (
            self._count - self._tail_count >= self._max or end - self._tail > cap
        ) and self._full(end):
            return False
        if gap < need:
            _ENTRY.pack_into(self._data, pos, 0, KIND_WRAP, 0, 0)
            pos = 0
        packer = self._structs.get(n)
        if packer is None:
            packer = self._struct(n)
        packer.pack_into(self._data, pos, n, kind, channel, t_ns, data)
        self._head = end
        self._count += 1
        words = self.words
        words[_HEAD_COUNT] = self._count
        words[_HEAD] = end  # last: publishes the entry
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

    :param ring: the mapped ring (:func:`map_ring`).
    """

    def __init__(self, ring: RingMap) -> None:
        self._map = ring
        self._cap = ring.capacity
        self._data = ring.data
        #: The header words; the consumer stores only :data:`CONSUMER_WORDS`.
        self.words = ring.words
        self._tail = self.words[_TAIL]
        self._count = self.words[_TAIL_COUNT]
        self._head = self._tail  # the producer's position, as last loaded

    def take(self) -> tuple[int, int, int, memoryview] | None:
        """The next entry ``(kind, channel, t_ns, data)``, or None when the ring is empty.
        ``data`` is a view of the ring's bytes, valid until :meth:`release` (copy what is
        kept).

        :raises RingCorrupt: a head the producer cannot have written.
        """
        tail = self._tail
        head = self._head
        if tail == head:
            head = self._head = self.words[_HEAD]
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
        start = pos + _ENTRY_SIZE
        self._tail = tail + need
        self._count += 1
        return kind, channel, t_ns, self._data[start : start + n]

    def take_many(self, limit: int) -> list[tuple[int, int, int, memoryview]]:
        """Up to ``limit`` entries (:meth:`take`'s, in order; empty when there are none).

        :raises RingCorrupt: the first head is not valid (one after a valid entry ends the
            batch instead, and the next call raises).
        """
        entries: list[tuple[int, int, int, memoryview]] = []
        while len(entries) < limit:
            try:
                entry = self.take()
            except RingCorrupt:
                if entries:
                    break
                raise
            if entry is None:
                break
            entries.append(entry)
        return entries

    def release(self) -> None:
        """Hand the space of every entry taken so far back to the producer (the views that
        :meth:`take` returned must not be read after this)."""
        self.words[_TAIL_COUNT] = self._count
        self.words[_TAIL] = self._tail

    @property
    def empty(self) -> bool:
        """Nothing left to take (as of now)."""
        return self._tail == self.words[_HEAD]


class LocalQueue:
    """The ring's two sides for a writer in a thread of the same process: the entries go
    through a deque (a put and a take cost 0.08 µs against the shared ring's 1.0-1.4 µs), the
    control words are in this process's memory (:func:`header_words`, the same indexes as a
    ring's header), so the writer's code is the same for both and nothing is shared memory.
    Producers may put from several threads without a lock (a deque's appends and pops are
    atomic in CPython, and only the consumer keeps counts); one consumer thread.

    :param max_entries: entries it holds.
    """

    def __init__(self, max_entries: int) -> None:
        self._entries: collections.deque[tuple[int, int, int, bytes]] = collections.deque()
        self._max = max_entries
        self._taken = 0
        self._released = 0
        #: The control words, as :class:`RingProducer` and :class:`RingConsumer` have them.
        self.words = header_words()

    def try_put(self, kind: int, channel: int, t_ns: int, data: bytes) -> bool:
        """Queue one entry (``data`` is kept, not copied: the encoders return new bytes);
        False when ``max_entries`` are pending (two threads putting at once may both pass
        that check: one entry more, never a lost one)."""
        if len(self._entries) + self._taken - self._released >= self._max:
            return False
        self._entries.append((kind, channel, t_ns, data))
        return True

    @property
    def pending(self) -> int:
        """Entries put and not yet released by the consumer (never less: the consumer counts
        an entry taken before it leaves the deque)."""
        return len(self._entries) + self._taken - self._released

    def leftovers(self) -> list[tuple[int, int]]:
        """``(kind, channel)`` of every entry not taken; once the consumer has stopped."""
        return [(entry[0], entry[1]) for entry in self._entries]

    def take(self) -> tuple[int, int, int, bytes] | None:
        """The next entry, or None when there is none."""
        if not self._entries:
            return None
        self._taken += 1
        return self._entries.popleft()

    def take_many(self, limit: int) -> list[tuple[int, int, int, bytes]]:
        """Up to ``limit`` entries, in order (empty when there are none)."""
        entries = self._entries
        count = min(limit, len(entries))
        self._taken += count
        return [entries.popleft() for _ in range(count)]

    def release(self) -> None:
        """Count every entry taken so far as handled (the producer may fill their places)."""
        self._released = self._taken

    @property
    def empty(self) -> bool:
        """Nothing left to take (as of now)."""
        return not self._entries
