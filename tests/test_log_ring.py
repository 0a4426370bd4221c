"""psmc_hil.log.ring: the shared-memory SPSC ring keeps entries whole and in order across
wrap-arounds, refuses what does not fit without writing, and detects a head it cannot trust."""

from __future__ import annotations

import os
import random
from collections.abc import Iterator

import pytest

from psmc_hil.log import ring


@pytest.fixture
def mapped() -> Iterator[ring.RingMap]:
    fd, capacity = ring.create(4096)
    mapping = ring.map_ring(fd, capacity)
    os.close(fd)
    yield mapping
    mapping.close()


def _copied(entry: tuple[int, int, int, memoryview] | None) -> tuple[int, int, int, bytes]:
    """A taken entry with its data copied out of the ring (the view lasts until release)."""
    assert entry is not None
    return entry[0], entry[1], entry[2], bytes(entry[3])


def test_entries_come_out_whole_and_in_order_across_many_wraps(mapped: ring.RingMap) -> None:
    producer = ring.RingProducer(mapped, 1000)
    consumer = ring.RingConsumer(mapped)
    rng = random.Random(7)
    sent: list[tuple[int, int, int, bytes]] = []
    got: list[tuple[int, int, int, bytes]] = []
    for i in range(5000):
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 300)))
        entry = (i % 3, i % 7, i * 1_000_003, data)
        while not producer.try_put(*entry):
            got.append(_copied(consumer.take()))  # full only while something is in it
            consumer.release()
        sent.append(entry)
    while (taken := consumer.take()) is not None:
        got.append(_copied(taken))
    consumer.release()
    assert got == sent
    assert producer.pending == 0 and consumer.empty


def test_a_full_ring_refuses_without_writing_until_space_is_released(
    mapped: ring.RingMap,
) -> None:
    producer = ring.RingProducer(mapped, 3)
    consumer = ring.RingConsumer(mapped)
    assert all(producer.try_put(0, 1, k, b"abc") for k in range(3))
    assert not producer.try_put(0, 1, 3, b"abc")  # the entry count
    assert _copied(consumer.take()) == (0, 1, 0, b"abc")
    assert not producer.try_put(0, 1, 3, b"abc")  # taken is not released yet
    consumer.release()
    assert producer.try_put(0, 1, 3, b"abc")
    with pytest.raises(ValueError, match="does not fit"):
        producer.try_put(0, 2, 5, bytes(mapped.capacity))
    assert [_copied(consumer.take()) for _ in range(3)] == [(0, 1, k, b"abc") for k in (1, 2, 3)]


def test_a_ring_full_of_bytes_refuses_the_entry_that_does_not_fit(mapped: ring.RingMap) -> None:
    producer = ring.RingProducer(mapped, 100)
    block = bytes(mapped.capacity // 4 - 16)  # with its 16-byte head: a quarter each
    assert all(producer.try_put(0, 1, k, block) for k in range(4))
    assert not producer.try_put(0, 1, 4, b"")
    consumer = ring.RingConsumer(mapped)
    assert _copied(consumer.take()) == (0, 1, 0, block)
    consumer.release()
    assert producer.try_put(0, 1, 4, block)  # wraps to the start


def test_leftovers_are_what_the_consumer_did_not_release(mapped: ring.RingMap) -> None:
    producer = ring.RingProducer(mapped, 100)
    for k in range(5):
        assert producer.try_put(k % 2, k, 0, b"x" * k)
    consumer = ring.RingConsumer(mapped)
    consumer.take()
    consumer.take()
    consumer.release()
    assert producer.leftovers() == [(0, 2), (1, 3), (0, 4)]


def test_a_head_the_producer_cannot_have_written_is_detected(mapped: ring.RingMap) -> None:
    producer = ring.RingProducer(mapped, 100)
    assert producer.try_put(0, 1, 0, b"hello")
    mapped.data[0:4] = (10_000).to_bytes(4, "little")  # a length past the published head
    with pytest.raises(ring.RingCorrupt):
        ring.RingConsumer(mapped).take()


def test_a_taken_entry_is_a_view_of_the_ring_until_released(mapped: ring.RingMap) -> None:
    producer = ring.RingProducer(mapped, 100)
    assert producer.try_put(0, 1, 2, b"hello")
    consumer = ring.RingConsumer(mapped)
    entry = consumer.take()
    assert entry is not None and isinstance(entry[3], memoryview) and entry[3] == b"hello"
    mapped.data[16:21] = b"HELLO"  # the entry's bytes in the ring: no copy was taken
    assert entry[3] == b"HELLO"


def test_the_ring_has_no_name_anyone_could_leave_behind() -> None:
    if not os.path.isdir("/dev/shm"):
        pytest.skip("no /dev/shm")
    before = set(os.listdir("/dev/shm"))
    fd, _capacity = ring.create(4096)
    try:
        assert set(os.listdir("/dev/shm")) == before
        assert os.fstat(fd).st_nlink == 0  # no directory entry anywhere
    finally:
        os.close(fd)


def test_a_batch_ends_before_a_bad_head_and_the_next_take_reports_it(
    mapped: ring.RingMap,
) -> None:
    producer = ring.RingProducer(mapped, 100)
    for k in range(3):
        assert producer.try_put(0, 1, k, b"abc")
    mapped.data[64:68] = (10_000).to_bytes(4, "little")  # the third entry's length
    consumer = ring.RingConsumer(mapped)
    assert [_copied(e) for e in consumer.take_many(10)] == [(0, 1, k, b"abc") for k in (0, 1)]
    with pytest.raises(ring.RingCorrupt):
        consumer.take_many(10)


def test_a_local_queue_takes_in_order_and_counts_what_is_released() -> None:
    queue = ring.LocalQueue(3)
    assert all(queue.try_put(0, 1, k, b"x") for k in range(3))
    assert not queue.try_put(0, 1, 3, b"x")
    assert queue.take_many(2) == [(0, 1, 0, b"x"), (0, 1, 1, b"x")]
    assert not queue.try_put(0, 1, 3, b"x")  # taken, not released
    queue.release()
    assert queue.try_put(0, 1, 3, b"x") and queue.pending == 2
    assert queue.leftovers() == [(0, 1), (0, 1)]


def test_a_local_queue_takes_two_producers_without_a_lock() -> None:
    """What the logger relies on when it puts without its lock: every entry of two threads
    arrives, each thread's in order, and nothing stays pending."""
    import threading

    queue = ring.LocalQueue(1 << 20)
    n = 20_000

    def produce(channel: int) -> None:
        for k in range(n):
            assert queue.try_put(0, channel, k, b"")

    threads = [threading.Thread(target=produce, args=(c,)) for c in (1, 2)]
    got: dict[int, list[int]] = {1: [], 2: []}
    for thread in threads:
        thread.start()
    while any(t.is_alive() for t in threads) or not queue.empty:
        for _kind, channel, t_ns, _data in queue.take_many(256):
            got[channel].append(t_ns)
        queue.release()
    assert got == {1: list(range(n)), 2: list(range(n))} and queue.pending == 0
