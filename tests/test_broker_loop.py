"""Broker event loop: the medium driven from the broker's thread, wake-ups from other threads,
connection limits, and descriptors beyond ``select()``'s range."""

from __future__ import annotations

import contextlib
import os
import resource
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
from bus_helpers import std, wait_for

from virtual_bus.broker import Broker, BrokerClient
from virtual_bus.errors import VirtualBusInitializationError, VirtualBusOperationError
from virtual_bus.medium import Medium
from virtual_bus.port import Port

_SELECT_LIMIT = 1024


@contextlib.contextmanager
def descriptors_used_up_to(limit: int) -> Iterator[None]:
    """Open /dev/null until the next descriptor this process gets is at least ``limit``.

    Raises the soft descriptor limit to the hard one for that (a common default is 1024,
    select()'s own limit); skips the test where the hard limit is too low.
    """
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    needed = limit + 64
    if hard != resource.RLIM_INFINITY and hard < needed:
        pytest.skip(f"needs {needed} file descriptors, the hard limit is {hard}")
    if soft != resource.RLIM_INFINITY and soft < needed:
        resource.setrlimit(resource.RLIMIT_NOFILE, (needed, hard))
    opened: list[int] = []
    try:
        while True:
            fd = os.open(os.devnull, os.O_RDONLY)
            opened.append(fd)
            if fd >= limit - 1:
                break
        yield
    finally:
        for fd in opened:
            os.close(fd)
        resource.setrlimit(resource.RLIMIT_NOFILE, (soft, hard))


@contextlib.contextmanager
def serving(path: Path, **broker_kw: int) -> Iterator[tuple[Broker, Medium]]:
    medium = Medium(clock="wall", name=str(path))
    broker = Broker(str(path), medium, **broker_kw)
    broker.start()
    try:
        yield broker, medium
    finally:
        broker.close()
        medium.close()


def test_frame_and_timer_from_another_thread_wake_the_broker(tmp_path: Path) -> None:
    path = tmp_path / "bus.sock"
    with serving(path) as (broker, medium), \
            can.Bus(interface="virtual_bus", channel=str(path)) as client:
        assert wait_for(lambda: broker.client_count == 1)
        local = Port(medium, name="local")
        try:
            local.send(std(0x123, b"\x05"))  # this thread, not the broker's
            msg = client.recv(timeout=5.0)
            assert msg is not None and msg.arbitration_id == 0x123 and msg.data == b"\x05"
            fired = threading.Event()
            ran_in: list[str] = []

            def timer() -> None:
                ran_in.append(threading.current_thread().name)
                fired.set()

            medium.schedule(time.monotonic_ns() + 1_000_000, timer)
            assert fired.wait(5.0)
            assert ran_in == ["broker"]
        finally:
            local.close()


def test_lockstep_medium_cannot_be_driven_externally(tmp_path: Path) -> None:
    medium = Medium()
    with pytest.raises(VirtualBusOperationError, match="wall-clock"):
        medium.drive_externally(lambda: None)
    with pytest.raises(VirtualBusInitializationError, match="wall-clock"):
        Broker(str(tmp_path / "bus.sock"), medium)
    wall = Medium(clock="wall")
    wall.close()
    assert wall.run_due() is None


def test_connections_beyond_max_clients_are_refused(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "bus.sock"
    with serving(path, max_clients=2) as (broker, _), \
            can.Bus(interface="virtual_bus", channel=str(path)) as a, \
            can.Bus(interface="virtual_bus", channel=str(path)) as b:
        assert wait_for(lambda: broker.client_count == 2)
        extra = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        extra.connect(str(path))
        extra.settimeout(5.0)
        assert extra.recv(100) == b""  # hung up on
        extra.close()
        assert "refused" in caplog.text
        a.send(std(0x321))
        msg = b.recv(5.0)
        assert msg is not None and msg.arbitration_id == 0x321
        assert broker.client_count == 2


def test_broker_refuses_a_descriptor_select_cannot_watch(tmp_path: Path) -> None:
    path = tmp_path / "bus.sock"
    with serving(path) as (broker, _):
        with descriptors_used_up_to(_SELECT_LIMIT):
            high = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            high.connect(str(path))  # the broker's end of it is beyond select()'s range
            high.settimeout(5.0)
            assert high.recv(100) == b""
            high.close()
        assert broker.client_count == 0
        with can.Bus(interface="virtual_bus", channel=str(path)) as a, \
                can.Bus(interface="virtual_bus", channel=str(path)) as b:
            assert wait_for(lambda: broker.client_count == 2)
            a.send(std(0x10))
            msg = b.recv(5.0)
            assert msg is not None and msg.arbitration_id == 0x10


def test_broker_cannot_start_where_select_cannot_serve(tmp_path: Path) -> None:
    path = tmp_path / "bus.sock"
    medium = Medium(clock="wall")
    try:
        with descriptors_used_up_to(_SELECT_LIMIT), \
                pytest.raises(VirtualBusInitializationError, match="select"):
            Broker(str(path), medium)
        assert not path.exists()
        with serving(path) as (broker, _):  # the medium of the failed one stays usable
            assert broker.client_count == 0
    finally:
        medium.close()


def test_client_with_a_high_descriptor_receives_and_times_out(tmp_path: Path) -> None:
    path = tmp_path / "bus.sock"
    proc = subprocess.Popen([sys.executable, "-m", "virtual_bus", "serve", "--socket", str(path)],
                            stderr=subprocess.PIPE)
    try:
        assert wait_for(path.exists, timeout=20.0)
        with descriptors_used_up_to(_SELECT_LIMIT):
            probe = os.open(os.devnull, os.O_RDONLY)
            os.close(probe)
            assert probe >= _SELECT_LIMIT  # so the clients' sockets are beyond select()
            rx = BrokerClient(str(path))
            tx = BrokerClient(str(path))
            try:
                assert rx.recv(0.01) is None
                tx.send(std(0x77, b"\x01\x02"))
                msg = rx.recv(5.0)
                assert msg is not None and msg.arbitration_id == 0x77
                assert msg.data == b"\x01\x02"
            finally:
                rx.close()
                tx.close()
    finally:
        proc.terminate()
        proc.wait(timeout=10)
