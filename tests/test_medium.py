"""Medium: frame timing, arbitration, delivery, lockstep clock, timers, load statistics."""

from __future__ import annotations

import hashlib
import random
import threading

import can
import pytest
from bus_helpers import std
from hypothesis import given, settings
from hypothesis import strategies as st

from virtual_bus.errors import VirtualBusInitializationError, VirtualBusOperationError
from virtual_bus.faults import faults_from_sequence
from virtual_bus.frame_timing import (
    arbitration_key,
    crc15,
    exact_frame_bits,
    stuff_bit_count,
    unstuffed_bits,
    worst_frame_bits,
)
from virtual_bus.medium import Medium, _copy_message
from virtual_bus.port import Port

# -- an independent, bit-by-bit reference of ISO 11898-1 framing -------------------------------


def reference_bits(can_id: int, extended: bool, remote: bool, data: bytes) -> int:
    def field(value: int, width: int) -> list[int]:
        return [(value >> (width - 1 - i)) & 1 for i in range(width)]

    bits = [0]
    if extended:
        bits += [*field(can_id >> 18, 11), 1, 1, *field(can_id & 0x3FFFF, 18)]
        bits += [1 if remote else 0, 0, 0]
    else:
        bits += [*field(can_id, 11), 1 if remote else 0, 0, 0]
    bits += field(len(data), 4)
    if not remote:
        for byte in data:
            bits += field(byte, 8)
    crc = 0
    for bit in bits:
        nxt = bit ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if nxt:
            crc ^= 0x4599
    bits += field(crc, 15)
    stuffed = 0
    run_value, run = None, 0
    for bit in bits:
        if bit == run_value:
            run += 1
        else:
            run_value, run = bit, 1
        if run == 5:
            stuffed += 1
            run_value, run = 1 - bit, 1
    return len(bits) + stuffed + 13


def test_all_zero_frame_hand_computed() -> None:
    # id 0, dlc 0: SOF..DLC are 19 zeros and the CRC of zeros is 0: 34 zeros, one stuff bit
    # after every 5 (6 in all), + 13 trailer bits (CRC delim, ACK 2, EOF 7, IFS 3) = 53.
    assert crc15(0, 19) == 0
    assert stuff_bit_count(0, 34) == 6
    assert exact_frame_bits(0, False, False, 0, b"") == 53


def test_stuffing_counts_stuff_bits_towards_next_run() -> None:
    # 00000 -> stuff 1, then 1111 makes five ones with the stuff bit -> another stuff.
    assert stuff_bit_count(0b000001111, 9) == 2
    assert stuff_bit_count(0b0000, 4) == 0
    assert stuff_bit_count(0b0101010101, 10) == 0
    assert stuff_bit_count(0b1111111111, 10) == 2
    assert stuff_bit_count(0b011111, 6) == 1  # the leading 0 is part of the stream


def test_worst_case_formula() -> None:
    for n in range(9):
        assert worst_frame_bits(False, False, n) == 55 + 10 * n
        assert worst_frame_bits(True, False, n) == 80 + 10 * n
    assert worst_frame_bits(False, True, 8) == 55


@settings(max_examples=300, deadline=None)
@given(st.booleans(), st.booleans(), st.binary(max_size=8), st.integers(0, 0x1FFFFFFF))
def test_exact_bits_match_reference(extended: bool, remote: bool, data: bytes, raw: int) -> None:
    can_id = raw if extended else raw & 0x7FF
    payload = b"" if remote else data
    bits = exact_frame_bits(can_id, extended, remote, len(data), payload)
    if remote:
        # the DLC field still carries the requested length
        assert bits == reference_bits(can_id, extended, True, bytes(len(data)))
    else:
        assert bits == reference_bits(can_id, extended, False, data)
    assert bits <= worst_frame_bits(extended, remote, len(payload))
    assert bits >= (67 if extended else 47) + 8 * len(payload)


def test_unstuffed_layout_standard() -> None:
    bits, count = unstuffed_bits(0x7FF, False, False, 1, b"\xff")
    assert count == 19 + 8
    assert format(bits, f"0{count}b") == "0" + "1" * 11 + "000" + "0001" + "1" * 8


def test_arbitration_key_order() -> None:
    assert arbitration_key(0x100, False, False) < arbitration_key(0x101, False, False)
    assert arbitration_key(0x100, False, False) < arbitration_key(0x100, False, True)
    assert arbitration_key(0x100, False, True) < arbitration_key(0x100 << 18, True, False)
    assert arbitration_key(0x0FF << 18 | 0x3FFFF, True, True) < arbitration_key(0x100, False, False)


def test_arbitration_lowest_id_first_and_busy_bus_waits() -> None:
    medium = Medium(frame_timing="worst")
    got: list[can.Message] = []
    Port(medium, got.append, name="rx")
    a, b, c = (Port(medium, name=n) for n in "abc")

    def all_at_once() -> None:  # devices sending at the same instant
        a.send(std(0x300))
        b.send(std(0x100))
        c.send(can.Message(arbitration_id=0x080 << 18, is_extended_id=True))
        c.send(std(0x080))

    medium.schedule(1000, all_at_once)
    medium.advance_to(1_000_000)
    assert [(m.arbitration_id, m.is_extended_id) for m in got] == [
        (0x080, False),
        (0x080 << 18, True),
        (0x100, False),
        (0x300, False),
    ]
    got.clear()

    def two_more() -> None:
        b.send(std(0x200))
        c.send(std(0x100))

    def busy_then_two() -> None:
        a.send(std(0x300))  # starts at once on the idle bus
        medium.schedule(medium.event_time_ns + 10_000, two_more)

    medium.schedule(2_000_000, busy_then_two)
    medium.advance_to(3_000_000)
    assert [m.arbitration_id for m in got] == [0x300, 0x100, 0x200]
    assert round(got[1].timestamp * 1e9) == 2_000_000 + 2 * 55_000


def test_sends_of_one_thread_go_out_in_order() -> None:
    medium = Medium(frame_timing="worst")
    got: list[can.Message] = []
    Port(medium, got.append)
    host = Port(medium)
    for can_id in (0x300, 0x100, 0x200):
        host.send(std(can_id))  # like SocketCAN's FIFO transmit queue
    assert [m.arbitration_id for m in got] == [0x300, 0x100, 0x200]
    assert [round(m.timestamp * 1e9) for m in got] == [55_000, 110_000, 165_000]


def test_fifo_for_equal_ids_and_end_of_frame_timestamps() -> None:
    medium = Medium(frame_timing="worst")
    got: list[can.Message] = []
    Port(medium, got.append)
    tx = Port(medium)
    for i in range(3):
        tx.send(std(0x200, bytes([i, 0])))
    medium.advance_to(1_000_000)
    assert [m.data[0] for m in got] == [0, 1, 2]
    frame_s = (55 + 20) * 1e-6
    assert [m.timestamp for m in got] == pytest.approx([frame_s, 2 * frame_s, 3 * frame_s])
    assert all(m.is_rx and m.channel == "" for m in got)


def test_sender_may_reuse_its_message() -> None:
    medium = Medium()
    got: list[can.Message] = []
    Port(medium, got.append)
    tx = Port(medium)
    msg = std(0x181, b"\x01")
    tx.send(msg)
    msg.data[0] = 99
    medium.advance_to(1_000_000)
    assert got[0].data == bytearray(b"\x01")


def test_receivers_share_one_copy_and_own_frames_only_if_asked() -> None:
    medium = Medium()
    a: list[can.Message] = []
    b: list[can.Message] = []
    own: list[can.Message] = []
    Port(medium, a.append)
    Port(medium, b.append)
    tx = Port(medium, own.append, receive_own=True)
    quiet: list[can.Message] = []
    tx2 = Port(medium, quiet.append)
    tx.send(std(0x10))
    tx2.send(std(0x11))
    medium.advance_to(1_000_000)
    assert a[0] is b[0]
    assert [m.arbitration_id for m in own] == [0x10, 0x11]
    assert own[0].is_rx is False and own[1].is_rx is True
    assert [m.arbitration_id for m in quiet] == [0x10]


def test_send_runs_the_reply_chain_and_recv_never_jumps_to_a_timer() -> None:
    medium = Medium(frame_timing="worst")
    host = Port(medium, name="host")
    fired: list[int] = []
    seen_by_device: list[int] = []

    def reply(msg: can.Message) -> None:
        seen_by_device.append(device.now_ns())  # inside a callback: the event's time
        device.send(std(0x580, bytes(msg.data)))

    device = Port(medium, reply, name="device")
    host.send(std(0x600, b"\x40"))  # request + reply are simulated within the send
    assert seen_by_device == [65_000]
    assert medium.event_time_ns == 2 * 65_000
    assert medium.now_ns() == 0  # ...but the clock does not move on a send
    reply_msg = host.recv(timeout=0)
    assert reply_msg is not None and reply_msg.arbitration_id == 0x580
    assert reply_msg.timestamp == pytest.approx(2 * 65e-6)
    assert medium.now_ns() == 2 * 65_000  # a receive moves it to the frame's end
    # with the bus quiescent, a receive does not run a timer: time does not jump
    medium.schedule(medium.now_ns() + 1_000_000, lambda: fired.append(medium.now_ns()))
    assert host.recv(timeout=0) is None
    assert fired == [] and medium.now_ns() == 2 * 65_000
    # a timer that falls inside a frame chain runs in time order, not skipped
    medium.schedule(medium.now_ns() + 10_000, lambda: fired.append(medium.now_ns()))
    host.send(std(0x600, b"\x41"))
    assert fired == [2 * 65_000 + 10_000]
    assert host.recv(timeout=0) is not None and medium.now_ns() == 4 * 65_000
    medium.advance_to(medium.now_ns() + 1_000_000)
    assert fired == [2 * 65_000 + 10_000, 2 * 65_000 + 1_000_000]


def test_advance_after_a_send_does_not_drift() -> None:
    medium = Medium(frame_timing="worst")
    echo = Port(medium)
    echo.on_frame = lambda msg: echo.send(std(0x181))
    host = Port(medium)
    for k in range(1, 4):
        host.send(std(0x080))
        medium.advance_to(medium.now_ns() + 1_000_000)
        assert medium.now_ns() == k * 1_000_000
    assert [round(m.timestamp * 1e9) for m in host.queue] == [
        k * 1_000_000 + 55_000 + 55_000 for k in range(3)
    ]


def test_frames_left_on_the_bus_by_advance_to_complete_in_order() -> None:
    medium = Medium(frame_timing="worst")
    got: list[can.Message] = []
    rx = Port(medium, name="rx")
    Port(medium, got.append)
    ticker = Port(medium)
    ticker.schedule(990_000, lambda: ticker.send(std(0x700, b"\x05")))
    medium.advance_to(1_000_000)  # the heartbeat is on the bus at 1 ms
    assert got == []
    host = Port(medium)
    host.send(std(0x100))  # queued behind it, then sent
    assert [m.arbitration_id for m in got] == [0x700, 0x100]
    assert [round(m.timestamp * 1e9) for m in got] == [990_000 + 65_000, 1_055_000 + 55_000]
    assert rx.recv(timeout=0) is not None


def test_timers_in_time_then_schedule_order() -> None:
    medium = Medium()
    port = Port(medium)
    order: list[str] = []
    port.schedule(2000, lambda: order.append("b"))
    port.schedule(1000, lambda: order.append("a"))
    port.schedule(2000, lambda: order.append("c"))
    cancelled = port.schedule(1500, lambda: order.append("x"))
    cancelled.cancel()
    medium.advance_to(1999)
    assert order == ["a"]
    medium.advance_to(2000)
    assert order == ["a", "b", "c"]
    assert port.now_ns() == 2000
    medium.advance_to(10)  # never goes back
    assert medium.now_ns() == 2000


def test_device_callback_error_is_counted_not_fatal() -> None:
    medium = Medium()
    got: list[can.Message] = []

    def broken(msg: can.Message) -> None:
        raise RuntimeError("device bug")

    Port(medium, broken)
    Port(medium, got.append)
    Port(medium).send(std(0x1))
    medium.advance_to(1_000_000)
    assert medium.callback_errors == 1 and len(got) == 1


def test_load_statistics_per_second() -> None:
    medium = Medium(frame_timing="worst")
    tx = Port(medium)
    frame_ns = (55 + 80) * 1000
    t = 0
    for _ in range(100):  # 100 frames of 8 bytes in the first second
        tx.send(std(0x181, bytes(8)))
        t += 1_000_000
        medium.advance_to(t)
    medium.advance_to(1_999_950_000)
    tx.send(std(0x181, bytes(8)))  # straddles the 2 s boundary
    medium.advance_to(3_500_000_000)
    report = medium.load_report()
    assert report.frames == 101 and report.error_frames == 0
    assert report.busy_ns == 101 * frame_ns
    by_second = {s.second: s for s in report.seconds}
    assert by_second[0].frames == 100
    assert by_second[0].busy_fraction == pytest.approx(100 * frame_ns / 1e9)
    assert by_second[1].busy_ns == 50_000 and by_second[1].frames == 0
    assert by_second[2].busy_ns == frame_ns - 50_000 and by_second[2].frames == 1
    assert by_second[3].frames == 0
    assert report.elapsed_ns == 3_500_000_000
    assert report.busy_fraction == pytest.approx(101 * frame_ns / 3.5e9)


def test_load_history_is_bounded() -> None:
    medium = Medium(frame_timing="worst", history_seconds=5)
    tx = Port(medium)
    for second in range(20):
        tx.send(std(0x1))
        medium.advance_to((second + 1) * 1_000_000_000)
    report = medium.load_report()
    assert len(report.seconds) == 5
    assert report.frames == 20


def test_bad_frames_and_bad_options() -> None:
    medium = Medium()
    port = Port(medium)
    with pytest.raises(VirtualBusOperationError):
        port.send(std(0x800))
    with pytest.raises(VirtualBusOperationError):
        port.send(can.Message(arbitration_id=1, is_extended_id=False, is_fd=True, data=bytes(12)))
    with pytest.raises(VirtualBusInitializationError):
        Medium(bitrate=0)
    with pytest.raises(VirtualBusInitializationError):
        Medium(frame_timing="fast")  # type: ignore[arg-type]
    port.close()
    with pytest.raises(VirtualBusOperationError):
        port.send(std(1))


def test_frame_time_depends_on_bitrate() -> None:
    assert Medium(bitrate=500_000, frame_timing="worst").frame_time_ns(std(1, bytes(8))) == 270_000


def test_wall_medium_delivers_with_epoch_timestamps() -> None:
    medium = Medium(clock="wall", name="w")
    try:
        rx = Port(medium)
        tx = Port(medium)
        with pytest.raises(VirtualBusOperationError):
            medium.advance_to(1)
        tx.send(std(0x123, b"\x01"))
        msg = rx.recv(timeout=5.0)
        assert msg is not None and msg.arbitration_id == 0x123
        assert msg.timestamp > 1.6e9
        assert rx.recv(timeout=0.01) is None
    finally:
        medium.close()


def test_other_threads_leave_frames_of_advance_to_for_the_clock_thread() -> None:
    medium = Medium(frame_timing="worst")
    rx = Port(medium)
    ticker = Port(medium)
    ticker.schedule(990_000, lambda: ticker.send(std(0x700)))
    medium.advance_to(1_000_000)
    result: list[can.Message | None] = []
    worker = threading.Thread(target=lambda: result.append(rx.recv(timeout=0)))
    worker.start()
    worker.join()
    assert result == [None] and medium.now_ns() == 1_000_000
    msg = rx.recv(timeout=0)  # the thread that advanced the clock completes it
    assert msg is not None and msg.arbitration_id == 0x700


def test_clock_moves_only_in_its_own_thread() -> None:
    medium = Medium(frame_timing="worst")
    rx = Port(medium)
    tx = Port(medium)
    tx.send(std(0x1))                       # simulated at once: the bus is at 55 µs
    assert medium.now_ns() == 0 and tx.now_ns() == 55_000
    tx.send(std(0x2))                       # it enters arbitration at 55 µs: the clock follows
    assert medium.now_ns() == 55_000 and tx.now_ns() == 110_000

    def elsewhere() -> None:
        tx.send(std(0x3))
        assert rx.recv(timeout=0) is not None

    worker = threading.Thread(target=elsewhere)
    worker.start()
    worker.join()
    assert medium.now_ns() == 55_000       # neither that send nor that receive moved it
    assert rx.recv(timeout=0) is not None and medium.now_ns() == 110_000


# -- the event order, pinned ---------------------------------------------------------------------

#: SHA-256 of what :func:`_busy_segment_digest` records, taken before the five dispatch loops of
#: medium.py became one event selection and one handler (issue 15).
BUSY_SEGMENT_SHA256 = "117608102ef8ed35f2f50347d1d8cf485b7eaa955667a818e1bc07c116ffda1a"


def _busy_segment_digest() -> str:
    """Every frame every port sees, in order, on a lockstep segment with replies from callbacks,
    timers (some cancelled), a fifo sender, receive_own, and delay, drop, corrupt, bus-off and
    babble faults; plus the load totals."""
    medium = Medium(seed=3, faults=faults_from_sequence([
        {"kind": "delay", "ids": [0x182], "delay": 0.00013, "start": 0.002, "end": 0.02},
        {"kind": "drop", "ids": [0x281], "probability": 0.3},
        {"kind": "corrupt", "ids": [0x181], "probability": 0.1},
        {"kind": "bus_off", "start": 0.011, "end": 0.0123},
        {"kind": "babble", "id": 0x7, "rate": 4000.0, "start": 0.015, "end": 0.017},
    ], "faults"))
    log: list[str] = []

    def record(who: str, m: can.Message) -> None:
        log.append(f"{who} {round(m.timestamp * 1e9)} {m.arbitration_id:x} {m.is_rx} "
                   f"{m.is_error_frame} {m.is_remote_frame} {m.dlc} {bytes(m.data).hex()}")

    gateway = Port(medium, name="gw", fifo=True, receive_own=True)
    timers = []

    def drive(node: int) -> Port:
        port = Port(medium, name=f"d{node}")

        def on_frame(m: can.Message) -> None:
            record(f"d{node}", m)
            if m.arbitration_id == 0x80:  # SYNC: reply now, and once more after a while
                port.send(std(0x180 + node, bytes([node, len(log) & 0xFF])))
                timers.append(port.schedule(medium.event_time_ns + 50_000 * node,
                                            lambda: port.send(std(0x280 + node, b"\x01\x02"))))
                if len(timers) % 3 == 0:
                    timers[-1].cancel()

        port.on_frame = on_frame
        return port

    drive(1)
    drive(2)
    for k in range(25):
        t0 = k * 1_000_000
        medium.advance_to(t0)
        gateway.send(std(0x80, b""))
        gateway.send(std(0x201, k.to_bytes(2, "little")))
        gateway.send(can.Message(arbitration_id=0x601, is_extended_id=False,
                                 is_remote_frame=True, dlc=8))
        while (m := gateway.recv(0)) is not None:
            record("gw", m)
        medium.advance_to(t0 + 600_000)
        while (m := gateway.recv(0)) is not None:
            record("gw", m)
    totals = medium.load_report()
    log.append(repr((totals.frames, totals.busy_ns, totals.error_frames, totals.lost_frames)))
    return hashlib.sha256("\n".join(log).encode()).hexdigest()


def test_event_order_is_pinned() -> None:
    assert _busy_segment_digest() == BUSY_SEGMENT_SHA256


def test_the_receivers_copy_equals_a_constructed_message() -> None:
    """``_copy_message`` writes can.Message's slots without its constructor (kept: the
    constructor costs ~0.5 µs more per copy, 7.3 copies a cycle, about 4-5 % of bench_gateway's
    loop, issue 15); every slot must equal the constructor's."""
    rng = random.Random(15)
    for _ in range(500):
        extended = rng.random() < 0.5
        remote = rng.random() < 0.2
        dlc = rng.randrange(9)
        data = bytes(rng.randrange(256) for _ in range(0 if remote else dlc))
        msg = can.Message(arbitration_id=rng.randrange(1 << (29 if extended else 11)),
                          is_extended_id=extended, is_remote_frame=remote, dlc=dlc, data=data,
                          timestamp=rng.random())
        copy = _copy_message(msg, "ch")
        expected = can.Message(arbitration_id=msg.arbitration_id, is_extended_id=extended,
                               is_remote_frame=remote, channel="ch", dlc=dlc,
                               data=None if remote else bytearray(data))
        for slot in can.Message.__slots__:
            if slot != "__weakref__":
                assert repr(getattr(copy, slot)) == repr(getattr(expected, slot)), slot
        assert copy.data is not msg.data
