"""A wall-clock broker notes when it fell behind its bus (virtual_bus.behind): a due event
handled, or a client's frame read, a millisecond or more late; nothing when it keeps up."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
from bus_helpers import std, wait_for

import virtual_bus.behind as behind_module
from virtual_bus.behind import BEHIND_NS, BehindLog, read_behind
from virtual_bus.broker import Broker, encode_record
from virtual_bus.medium import Medium


@pytest.fixture
def served(tmp_path: Path) -> Iterator[tuple[Broker, Medium, BehindLog, Path]]:
    sock = tmp_path / "bus.sock"
    log_path = tmp_path / "behind.txt"
    medium = Medium(clock="wall", name=str(sock))
    behind = BehindLog(str(log_path))
    broker = Broker(str(sock), medium, behind=behind)
    broker.start()
    yield broker, medium, behind, log_path
    broker.close()
    medium.close()
    behind.close()


def test_a_busy_event_makes_the_next_one_late_and_is_noted(
    served: tuple[Broker, Medium, BehindLog, Path],
) -> None:
    """A timer that holds the broker's thread 4 ms: the bus stands still from its due time
    until the turn that ran it (and the timer due 1 ms after it) ends: one line."""
    _, medium, _, log_path = served
    t = time.monotonic_ns() + 20_000_000
    done: list[int] = []

    def hold() -> None:
        end = time.monotonic_ns() + 4_000_000
        while time.monotonic_ns() < end:
            pass

    medium.schedule(t, hold)
    medium.schedule(t + 1_000_000, lambda: done.append(time.monotonic_ns()))
    assert wait_for(lambda: bool(done))
    assert wait_for(lambda: bool(read_behind(str(log_path))))  # noted after the turn ends
    spans = dict(read_behind(str(log_path)))  # (a loaded machine may add stalls of its own)
    assert t in spans  # from the first event of the turn that ended late
    assert 4_000_000 <= spans[t] <= done[0] - t + 1_000_000


def test_a_frame_that_waited_to_be_read_is_noted_and_a_fresh_one_is_not(
    served: tuple[Broker, Medium, BehindLog, Path],
) -> None:
    broker, _, behind, log_path = served
    sock = broker.path
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as raw, can.Bus(
        interface="virtual_bus", channel=sock
    ) as rx:
        raw.connect(sock)
        assert wait_for(lambda: broker.client_count == 2)
        fresh = time.monotonic_ns()
        raw.sendall(encode_record(std(0x100), fresh))  # sent now
        assert rx.recv(timeout=5.0) is not None
        raw.sendall(encode_record(std(0x100), 1))  # not a send time of this machine's clock
        assert rx.recv(timeout=5.0) is not None
        quick = time.monotonic_ns() - fresh < BEHIND_NS  # (a loaded machine may stall it)
        assert behind.count == 0 or not quick
        time.sleep(0.01)  # the broker started over 5 ms ago (an older time is not a send's)
        sent = time.monotonic_ns() - 5_000_000  # as if the broker had not run for 5 ms
        raw.sendall(encode_record(std(0x101), sent))
        assert rx.recv(timeout=5.0) is not None
    assert wait_for(lambda: any(start == sent for start, _ in read_behind(str(log_path))))
    spans = read_behind(str(log_path))
    assert all(start != 1 for start, _ in spans)
    assert next(length for start, length in spans if start == sent) >= 5_000_000


def test_a_broker_that_keeps_up_notes_nothing(
    served: tuple[Broker, Medium, BehindLog, Path],
) -> None:
    """Timers every 0.2 ms for 50 ms: no note unless one of them ran half a millisecond late
    (a loaded machine does stall this test's broker now and then), and a note starts at the
    due time of one of them."""
    _, medium, behind, log_path = served
    t = time.monotonic_ns() + 5_000_000
    ran: list[tuple[int, int]] = []  # (due, ran at)
    for k in range(250):
        due = t + k * 200_000
        medium.schedule(due, lambda due=due: ran.append((due, time.monotonic_ns())))
    assert wait_for(lambda: len(ran) == 250)
    time.sleep(0.01)  # a note comes after the turn that ran the last timer
    late = {due for due, at in ran if at - due >= BEHIND_NS // 2}
    spans = read_behind(str(log_path))
    if not late:  # a stall of 1 ms makes a timer due in it run 0.8 ms late or more
        assert behind.count == 0 and spans == []
    assert {start for start, _ in spans} <= {due for due, _ in ran}  # the only events here


def test_the_file_merges_overlaps_skips_cut_lines_and_may_be_missing(tmp_path: Path) -> None:
    path = tmp_path / "behind.txt"
    assert read_behind(str(path)) == []
    path.write_text("100 50\n120 100\n400 10\ngarbage\n-5 3\n500\n900 1")
    assert read_behind(str(path)) == [(100, 120), (400, 10), (900, 1)]


def test_the_file_is_bounded_and_counting_goes_on(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(behind_module, "MAX_LINES", 3)
    path = tmp_path / "behind.txt"
    log = BehindLog(str(path))
    for k in range(5):
        log.note(k * 10 * BEHIND_NS, k * 10 * BEHIND_NS + (k + 1) * BEHIND_NS)
    log.close()
    assert log.count == 5 and log.longest_ns == 5 * BEHIND_NS
    assert len(path.read_text().splitlines()) == 3
    counting = BehindLog()
    counting.note(0, 2 * BEHIND_NS)
    assert counting.count == 1


def test_serve_with_an_unwritable_behind_log_is_one_line_and_exit_2(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "virtual_bus", "serve", "--socket", str(tmp_path / "s.sock"),
         "--behind-log", str(tmp_path / "no" / "such" / "dir" / "behind.txt")],
        capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert lines[-1].startswith("python -m virtual_bus serve: --behind-log ")
    assert "No such file or directory" in lines[-1]
    assert not (tmp_path / "s.sock").exists()
