"""The virtual rig in real time: a broker and the simulated drives in their own processes.

``psmc-hil run --virtual --realtime`` starts ``python -m virtual_bus serve`` and
``python -m virtual_bus drives`` as child processes, waits until every configured drive has
announced itself on the bus, and stops both (SIGTERM, then SIGKILL) when the run ends.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import TracebackType

import can

from psmc_hil.errors import HilError

#: How long the broker and the drives get to come up, s (wall clock).
_START_TIMEOUT_S = 15.0
_NMT_BOOTUP_BASE = 0x700
_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    """In the child: get SIGTERM when the gateway dies, even by ``kill -9`` (Linux prctl)."""
    libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
    libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)


class RigStartError(HilError, RuntimeError):
    """The broker or the simulated drives did not come up."""


class RealtimeRig:
    """Broker + simulated drives as child processes, for one run (a context manager).

    :param resolved_yaml: the gateway's resolved configuration (every default and override
        filled in); the drives process builds its rig from it.
    :param node_ids: the drives to wait for.
    :param start: where the plant's tool starts, m (the trajectory's first point).
    """

    def __init__(self, resolved_yaml: str, node_ids: list[int], start: tuple[float, float]) -> None:
        self._nodes = node_ids
        self._start = start
        self._dir = tempfile.mkdtemp(prefix="psmc-hil-")
        self._config = Path(self._dir) / "config.yaml"
        self._config.write_text(resolved_yaml, encoding="utf-8")
        #: the broker's Unix socket: the python-can channel of the gateway's bus.
        self.socket = os.path.join(self._dir, "bus.sock")
        self._procs: list[subprocess.Popen[bytes]] = []

    def __enter__(self) -> RealtimeRig:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    def _spawn(self, *args: str) -> subprocess.Popen[bytes]:
        proc = subprocess.Popen(
            [sys.executable, "-m", "virtual_bus", *args],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None,
        )
        self._procs.append(proc)
        return proc

    def _fail(self, proc: subprocess.Popen[bytes], what: str) -> RigStartError:
        if proc.poll() is None:
            proc.terminate()
        try:
            _, err_bytes = proc.communicate(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err_bytes = proc.communicate()
        self.stop()
        err = err_bytes.decode(errors="replace").strip() if err_bytes else ""
        last = err.splitlines()[-1] if err else f"exit code {proc.returncode}"
        return RigStartError(f"{what} did not start: {last}")

    def start_broker(self) -> None:
        """Start the broker and wait for its socket.

        :raises RigStartError: it exited or its socket did not appear in time.
        """
        broker = self._spawn("serve", "--socket", self.socket)
        deadline = time.monotonic() + _START_TIMEOUT_S
        while not self._accepting():
            if broker.poll() is not None or time.monotonic() > deadline:
                raise self._fail(broker, "the virtual bus broker")
            time.sleep(0.02)

    def _accepting(self) -> bool:
        """The broker's socket exists and accepts a connection (bound is not yet listening)."""
        if not os.path.exists(self.socket):
            return False
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            probe.connect(self.socket)
        except OSError:
            return False
        finally:
            probe.close()
        return True

    def start_drives(self, bus: can.BusABC) -> None:
        """Start the simulated drives and wait, on ``bus``, for each one's boot-up message.

        :raises RigStartError: the drives process exited or a drive stayed silent.
        """
        drives = self._spawn(
            "drives",
            "--config",
            str(self._config),
            "--socket",
            self.socket,
            "--start",
            repr(self._start[0]),
            repr(self._start[1]),
        )
        waiting = {_NMT_BOOTUP_BASE + n for n in self._nodes}
        deadline = time.monotonic() + _START_TIMEOUT_S
        while waiting:
            if drives.poll() is not None or time.monotonic() > deadline:
                raise self._fail(drives, "the simulated drives")
            msg = bus.recv(0.1)
            if msg is not None:
                waiting.discard(msg.arbitration_id)

    def stop(self) -> None:
        """Stop the child processes (drives first); idempotent."""
        for proc in reversed(self._procs):
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in reversed(self._procs):
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            if proc.stderr:
                proc.stderr.close()
        self._procs.clear()
        for name in ("bus.sock", "config.yaml"):
            path = os.path.join(self._dir, name)
            if os.path.exists(path):
                os.unlink(path)
        if os.path.isdir(self._dir):
            os.rmdir(self._dir)
