"""The bus the peer suites get when they ask python-can for ``interface="virtual"``.

python-can's and canopen's own tests open their buses as ``can.Bus(interface="virtual", ...)``
(or through ``can.rc``, ``Network.connect``). ``conftest.py`` points python-can's registry entry
``virtual`` at :class:`PeerBus`, so every one of those buses is a ``virtual_bus`` bus in the mode
chosen by ``VIRTUAL_BUS_PEER_MODE``; the test code itself is unchanged:

- ``wall``: an in-process medium on the wall clock, one per channel;
- ``broker``: one ``python -m virtual_bus serve`` process per channel, the bus its client.
"""

from __future__ import annotations

import atexit
import os
import re
import socket
import subprocess
import sys
import tempfile
import threading
import time
from typing import Any

from virtual_bus.bus import VirtualBus

#: ``reference``: python-can's own ``virtual`` interface, unpatched (the baseline to compare to).
MODES = ("wall", "broker", "reference")
MODE = os.environ.get("VIRTUAL_BUS_PEER_MODE", "")

_BROKERS: dict[str, subprocess.Popen[bytes]] = {}
_BROKERS_LOCK = threading.Lock()
_SOCKET_DIR = tempfile.mkdtemp(prefix="virtual-bus-peer-")


def _socket_for(channel: object) -> str:
    """The socket of the broker serving ``channel`` (started on first use)."""
    name = re.sub(r"[^A-Za-z0-9_.-]", "_", "default" if channel is None else str(channel))
    path = os.path.join(_SOCKET_DIR, f"{name}.sock")
    with _BROKERS_LOCK:
        if path not in _BROKERS:
            _BROKERS[path] = subprocess.Popen(
                [sys.executable, "-m", "virtual_bus", "serve", "--socket", path],
                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            )
            _wait_accepting(path, _BROKERS[path])
    return path


def _wait_accepting(path: str, proc: subprocess.Popen[bytes]) -> None:
    deadline = time.monotonic() + 30.0
    while True:
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            probe.connect(path)
            return
        except OSError:
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"the broker for {path} did not start") from None
            time.sleep(0.02)
        finally:
            probe.close()


def stop_brokers() -> None:
    """Stop every broker this process started."""
    with _BROKERS_LOCK:
        for proc in _BROKERS.values():
            proc.terminate()
        for proc in _BROKERS.values():
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        _BROKERS.clear()


atexit.register(stop_brokers)


class PeerBus(VirtualBus):
    """``virtual_bus`` in the peer mode, for a bus a peer suite opened as ``virtual``."""

    def __init__(self, channel: Any = None, **kwargs: Any) -> None:
        if MODE == "broker":
            super().__init__(channel=_socket_for(channel), **kwargs)
        else:
            super().__init__(channel="virtual_bus0" if channel is None else channel,
                             clock="wall", **kwargs)
