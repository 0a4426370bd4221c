"""Broker: Unix-socket permissions, frame exchange, garbage clients, CLI life cycle."""

from __future__ import annotations

import os
import signal
import socket
import stat
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
from bus_helpers import std, wait_for

from cia402.frames import CAN_ERR_BUSOFF
from virtual_bus.__main__ import load_fault_file
from virtual_bus.__main__ import main as cli_main
from virtual_bus.broker import (
    RECORD_SIZE,
    Broker,
    WireError,
    decode_option,
    decode_record,
    encode_option,
    encode_record,
)
from virtual_bus.errors import SpecError, VirtualBusInitializationError, VirtualBusOperationError
from virtual_bus.faults import BusOffFault, DropFault, IdSelector, Window
from virtual_bus.medium import MAX_BACKDATE_NS, Medium
from virtual_bus.port import BusPort


def start_broker(path: Path, **medium_kw: object) -> tuple[Broker, Medium]:
    medium = Medium(clock="wall", name=str(path), **medium_kw)  # type: ignore[arg-type]
    try:
        broker = Broker(str(path), medium)
    except BaseException:
        medium.close()  # its clock thread would outlive the test
        raise
    broker.start()
    return broker, medium


@pytest.fixture
def sock_path(tmp_path: Path) -> Path:
    return tmp_path / "bus.sock"


@pytest.fixture
def broker(sock_path: Path) -> Iterator[Broker]:
    b, medium = start_broker(sock_path)
    yield b
    b.close()
    medium.close()


def test_record_round_trip_and_validation() -> None:
    msg = can.Message(arbitration_id=0x1ABCDEF0, is_extended_id=True, data=[1, 2, 3])
    record = encode_record(msg, 1_700_000_000_123_456_789)
    assert len(record) == RECORD_SIZE
    back = decode_record(record, allow_error=False)
    assert back.equals(msg, timestamp_delta=None)
    assert back.timestamp == pytest.approx(1_700_000_000.123456789, abs=1e-6)
    remote = decode_record(
        encode_record(
            can.Message(arbitration_id=5, is_extended_id=False, is_remote_frame=True, dlc=3), 0
        ),
        False,
    )
    assert remote.is_remote_frame and remote.dlc == 3 and remote.data == bytearray()
    bad = bytearray(record)
    bad[0:2] = b"XX"
    with pytest.raises(WireError, match="magic"):
        decode_record(bytes(bad), False)
    bad = bytearray(record)
    bad[8] = 9
    with pytest.raises(WireError, match="dlc"):
        decode_record(bytes(bad), False)
    std_big = bytearray(encode_record(std(0x7FF), 0))
    std_big[4:8] = (0x800).to_bytes(4, "little")
    with pytest.raises(WireError, match="range"):
        decode_record(bytes(std_big), False)
    err = encode_record(
        can.Message(arbitration_id=0x40, is_extended_id=False, is_error_frame=True, data=bytes(8)),
        0,
    )
    with pytest.raises(WireError, match="flags"):
        decode_record(err, allow_error=False)
    assert decode_record(err, allow_error=True).is_error_frame


def test_socket_is_owner_only(broker: Broker, sock_path: Path) -> None:
    mode = os.stat(sock_path).st_mode
    assert stat.S_ISSOCK(mode)
    assert stat.S_IMODE(mode) == 0o600


def test_two_clients_exchange_frames(broker: Broker, sock_path: Path) -> None:
    with (
        can.Bus(interface="virtual_bus", channel=str(sock_path)) as a,
        can.Bus(interface="virtual_bus", channel=str(sock_path)) as b,
    ):
        assert "broker" in a.channel_info
        assert wait_for(lambda: broker.client_count == 2)
        before = time.time()
        for i in range(10):
            a.send(std(0x200 + i, bytes([i])))
        b.send(can.Message(arbitration_id=0x18FF0001, is_extended_id=True, data=[7, 7]))
        got_b = [b.recv(timeout=5.0) for _ in range(10)]
        got_a = a.recv(timeout=5.0)
        assert [m.arbitration_id for m in got_b if m is not None] == [0x200 + i for i in range(10)]
        assert got_a is not None and got_a.arbitration_id == 0x18FF0001 and got_a.is_extended_id
        stamps = [m.timestamp for m in got_b if m is not None]
        assert stamps == sorted(stamps) and before - 1.0 < stamps[0] < time.time() + 1.0
        assert a.recv(timeout=0.02) is None  # nothing echoed back to the sender


def test_option_record_round_trip_and_validation() -> None:
    assert decode_option(encode_option(True)) is True
    assert decode_option(encode_option(False)) is False
    assert decode_option(encode_record(std(1), 0)) is None
    bad = bytearray(encode_option(True))
    bad[8] = 1  # a dlc in an option record
    with pytest.raises(WireError, match="bad option record"):
        decode_option(bytes(bad))
    own = encode_record(std(0x12, b"\x01"), 5, own=True)
    with pytest.raises(WireError, match="bad flags"):
        decode_record(own, allow_error=False)  # a client cannot claim an echo
    assert decode_record(own, allow_error=True).is_rx is False


def test_garbage_client_is_dropped_others_continue(
    broker: Broker, sock_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    with (
        can.Bus(interface="virtual_bus", channel=str(sock_path)) as a,
        can.Bus(interface="virtual_bus", channel=str(sock_path)) as b,
    ):
        for garbage in (b"GARBAGE!" * 4, bytes(encode_record(std(1), 0))[:8] + b"\x09" + bytes(19)):
            rogue = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            rogue.connect(str(sock_path))
            rogue.settimeout(5.0)
            rogue.sendall(garbage)
            assert rogue.recv(100) == b""  # the broker hung up on it
            rogue.close()
        assert "garbage" in caplog.text
        assert wait_for(lambda: broker.client_count == 2)
        a.send(std(0x123, b"\x01"))
        msg = b.recv(timeout=5.0)
        assert msg is not None and msg.arbitration_id == 0x123


def test_refuses_non_socket_and_live_socket_removes_stale(tmp_path: Path) -> None:
    regular = tmp_path / "plain.sock"
    regular.write_text("not a socket")
    with pytest.raises(VirtualBusInitializationError, match="not a socket"):
        start_broker(regular)
    stale = tmp_path / "stale.sock"
    dead = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    dead.bind(str(stale))
    dead.close()  # leaves the file behind, nobody listening
    broker, medium = start_broker(stale)
    try:
        other = Medium(clock="wall")
        with pytest.raises(VirtualBusInitializationError, match="already"):
            Broker(str(stale), other)
        other.close()
    finally:
        broker.close()
        medium.close()
    assert not stale.exists()
    with pytest.raises(VirtualBusInitializationError, match="wall"):
        Broker(str(tmp_path / "x.sock"), Medium())


def test_broker_gone_raises_operation_error(sock_path: Path) -> None:
    broker, medium = start_broker(sock_path)
    bus = can.Bus(interface="virtual_bus", channel=str(sock_path))
    try:
        broker.close()
        with pytest.raises(VirtualBusOperationError):
            bus.recv(timeout=5.0)
    finally:
        bus.shutdown()
        medium.close()


def test_faults_apply_to_broker_traffic(sock_path: Path) -> None:
    drop = DropFault(IdSelector(frozenset({0x181}), None), 1.0, Window())
    broker, medium = start_broker(sock_path, faults=(drop,))
    try:
        with (
            can.Bus(interface="virtual_bus", channel=str(sock_path)) as a,
            can.Bus(interface="virtual_bus", channel=str(sock_path)) as b,
        ):
            assert wait_for(lambda: broker.client_count == 2)
            a.send(std(0x181))
            a.send(std(0x182))
            msg = b.recv(timeout=5.0)
            assert msg is not None and msg.arbitration_id == 0x182
            assert medium.load_report().lost_frames == 1
    finally:
        broker.close()
        medium.close()


def test_busport_device_behind_the_broker(broker: Broker, sock_path: Path) -> None:
    with (
        can.Bus(interface="virtual_bus", channel=str(sock_path)) as dev_bus,
        can.Bus(interface="virtual_bus", channel=str(sock_path)) as host,
    ):
        assert wait_for(lambda: broker.client_count == 2)
        port = BusPort(dev_bus, name="echo")
        port.on_frame = lambda msg: port.send(std(msg.arbitration_id - 0x80, bytes(msg.data)))
        port.schedule(port.now_ns() + 1_000_000, lambda: port.send(std(0x701, b"\x7f")))
        try:
            boot = host.recv(timeout=5.0)
            assert boot is not None and boot.arbitration_id == 0x701
            host.send(std(0x601, b"\x40"))
            reply = host.recv(timeout=5.0)
            assert reply is not None and reply.arbitration_id == 0x581
            assert reply.data == bytearray(b"\x40")
        finally:
            port.close()


def serve_command(sock: Path, faults: Path) -> list[str]:
    """``python -m virtual_bus serve --socket SOCK --faults FILE``."""
    return [sys.executable, "-m", "virtual_bus", "serve", "--socket", str(sock),
            "--faults", str(faults)]


def test_cli_serves_and_stops_cleanly_on_sigterm(sock_path: Path, tmp_path: Path) -> None:
    faults = tmp_path / "faults.yaml"
    faults.write_text("bus_faults:\n  - {kind: drop, ids: [0x181]}\n")
    proc = subprocess.Popen(
        serve_command(sock_path, faults),
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert wait_for(sock_path.exists, timeout=20.0)
        with (
            can.Bus(interface="virtual_bus", channel=str(sock_path)) as a,
            can.Bus(interface="virtual_bus", channel=str(sock_path)) as b,
        ):
            b.send(std(0x7FF))  # b was accepted after a: once a hears b,
            assert a.recv(timeout=5.0) is not None  # both are attached
            a.send(std(0x181))
            a.send(std(0x100))
            msg = b.recv(timeout=5.0)
            assert msg is not None and msg.arbitration_id == 0x100
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20.0) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert not sock_path.exists()


def test_cli_mlockall_locks_the_brokers_memory_or_says_why_not(
        sock_path: Path, tmp_path: Path) -> None:
    faults = tmp_path / "faults.yaml"
    faults.write_text("bus_faults: []\n")
    proc = subprocess.Popen([*serve_command(sock_path, faults), "--mlockall"],
                            stderr=subprocess.PIPE, text=True)
    try:
        assert wait_for(sock_path.exists, timeout=20.0)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=20.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0
    assert "memory locked (mlockall)" in err or "mlockall failed" in err


def test_cli_bad_fault_file_exits_2(sock_path: Path, tmp_path: Path) -> None:
    faults = tmp_path / "faults.yaml"
    faults.write_text("- {kind: drop, probability: 2}\n")
    proc = subprocess.run(
        serve_command(sock_path, faults),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert "faults[0].probability" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert not sock_path.exists()


def test_bus_off_over_the_broker(sock_path: Path) -> None:
    window = BusOffFault(Window(start=1.5, end=60.0))
    broker, medium = start_broker(sock_path, faults=(window,))
    try:
        with can.Bus(interface="virtual_bus", channel=str(sock_path)) as bus:
            assert bus.state == can.BusState.ACTIVE
            err = bus.recv(timeout=30.0)         # CAN_ERR_BUSOFF at the window start
            assert err is not None and err.is_error_frame
            assert err.arbitration_id == CAN_ERR_BUSOFF
            assert bus.state == can.BusState.ERROR
            with pytest.raises(VirtualBusOperationError, match="bus-off"):
                bus.send(std(0x1))
    finally:
        broker.close()
        medium.close()


@pytest.mark.parametrize(
    "text",
    [
        "- {kind: drop, ids: [0x181]}\n",
        "bus_faults:\n  - {kind: drop, ids: [0x181]}\n",
        "rig:\n  bus_faults:\n    - {kind: drop, ids: [0x181]}\n",
    ],
)
def test_fault_file_forms(tmp_path: Path, text: str) -> None:
    path = tmp_path / "f.yaml"
    path.write_text(text)
    (fault,) = load_fault_file(str(path))
    assert isinstance(fault, DropFault) and fault.select.matches(0x181)


def test_fault_file_errors(tmp_path: Path) -> None:
    path = tmp_path / "f.yaml"
    path.write_text("faults: []\n")
    with pytest.raises(SpecError, match="unknown key"):
        load_fault_file(str(path))
    path.write_text("rig:\n  bus_faults:\n    - {kind: drop, ids: [0x20000000]}\n")
    with pytest.raises(SpecError) as info:
        load_fault_file(str(path))
    assert info.value.path.endswith("rig.bus_faults[0].ids[0]")
    with pytest.raises(SpecError, match="cannot read"):
        load_fault_file(str(tmp_path / "missing.yaml"))


def test_drives_command_is_imported_lazily(monkeypatch: pytest.MonkeyPatch,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    import importlib

    def refuse(name: str) -> object:
        raise ImportError(f"No module named {name!r}")

    monkeypatch.setattr(importlib, "import_module", refuse)
    assert cli_main(["drives", "--config", "x.yaml"]) == 2
    assert "not available" in capsys.readouterr().err


def test_a_burst_arrives_complete_and_in_order(broker: Broker, sock_path: Path) -> None:
    with (
        can.Bus(interface="virtual_bus", channel=str(sock_path)) as a,
        can.Bus(interface="virtual_bus", channel=str(sock_path)) as b,
    ):
        assert wait_for(lambda: broker.client_count == 2)
        for i in range(1000):
            a.send(std(0x300, i.to_bytes(2, "little")))
        got = [b.recv(timeout=10.0) for _ in range(1000)]
        assert [int.from_bytes(m.data, "little") for m in got if m is not None] == list(
            range(1000))


def _raw_client(path: Path) -> socket.socket:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.connect(str(path))
    return sock


def _start_of_frame(broker: Broker, sock_path: Path, ago_ns: int) -> tuple[int, int, int]:
    """Send one frame as a raw client with a send time ``ago_ns`` in the past; the times
    before the send and after its reception, and the frame's start on the bus, all on the
    (shared) monotonic clock, ns."""
    medium = broker.medium
    with _raw_client(sock_path) as sender, can.Bus(interface="virtual_bus",
                                                   channel=str(sock_path)) as rx:
        assert wait_for(lambda: broker.client_count == 2)
        msg = std(0x123, b"\x01\x02")
        before = time.monotonic_ns()
        sender.sendall(encode_record(msg, max(0, before - ago_ns)))
        got = rx.recv(timeout=5.0)
        after = time.monotonic_ns()
    assert got is not None and got.arbitration_id == 0x123
    start = round(got.timestamp * 1e9) - medium._epoch_offset_ns - medium.frame_time_ns(msg)
    return before, start, after


def test_a_frame_enters_arbitration_at_its_clients_send_time(
        broker: Broker, sock_path: Path) -> None:
    """A client's record carries its CLOCK_MONOTONIC send time: on an idle bus the frame
    starts then, not when the broker got round to reading it."""
    starts = [_start_of_frame(broker, sock_path, 200_000) for _ in range(5)]
    # never before its send time; exactly then unless the broker read it over 300 µs late
    # (then it is 500 µs before the read: MAX_BACKDATE_NS), which a loaded machine may do once
    assert all(start >= before - 200_000 - 5_000 for before, start, _ in starts)
    assert any(abs(before - 200_000 - start) < 5_000 for before, start, _ in starts)


def test_a_stale_or_future_send_time_is_bounded(broker: Broker, sock_path: Path) -> None:
    """At most MAX_BACKDATE_NS before the broker read it; a time in the future is now."""
    before, start, after = _start_of_frame(broker, sock_path, 10_000_000_000)
    assert 0 < before - start <= MAX_BACKDATE_NS + 5_000
    before, start, after = _start_of_frame(broker, sock_path, -5_000_000)
    assert before - 5_000 <= start <= after
