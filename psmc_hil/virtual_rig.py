"""The virtual rig in real time: the simulated drives and the plant in their own process.

``psmc-hil run --virtual --realtime`` starts the rig's own CLI (``python -m virtual_bus``, the
command of :meth:`psmc_hil.rig_seam.RigProvider.command`) as ``serve --drives FILE``: one
child process, the broker, which hosts the simulated drives and the plant on its own medium
(in-process ports). A SYNC then crosses one socket hop to reach the drives and their TPDOs
one hop back, as on hardware, where the drives sit on the bus itself. The broker runs under
SCHED_FIFO where that is permitted (:data:`RIG_PRIORITY`), else with normal scheduling; it
polls instead of sleeping just before each bus event and around the expected SYNC
(:data:`RIG_SPIN_S`); on a machine with two or more CPUs it gets a CPU of its own and the
gateway's process the others (:func:`split_cpus`), as real drives compute on their own
processors.

``drives_in_broker=False`` keeps the older layout, for comparison (``tools/bench_realtime.py
--drives-process``): ``serve`` plus ``drives`` as a
client of it, two hops each way. Either way the gateway waits until the rig is up and stops
the children (SIGTERM, then SIGKILL) when the run ends.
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
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType

import can
import yaml

from cia402.objects import COB_HEARTBEAT
from psmc_hil.errors import HilError

#: The broker's ``--behind-log`` in the rig's directory.
_BEHIND_LOG = "behind.txt"
#: How long the broker and the drives get to come up, s (wall clock).
_START_TIMEOUT_S = 15.0
#: SCHED_FIFO priority of the broker hosting the simulated drives: above every normal task
#: (the gateway's log writer, other jobs), so a frame's end and the drives' reply to SYNC are
#: processed when they are due; below the gateway's own loop when that asks for SCHED_FIFO
#: (``loop.priority``, typically 50 or more). Refused (no root or CAP_SYS_NICE): normal
#: scheduling, one warning in the broker's log.
RIG_PRIORITY = 20
#: The broker polls for the last this many s before each bus event (``serve --spin``), so the
#: end of the SYNC and of the last TPDO are handled when they are due.
RIG_SPIN_S = 50e-6
_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    """In the child: get SIGTERM when the gateway dies, even by ``kill -9`` (Linux prctl)."""
    libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
    libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)


def split_cpus(allowed: set[int], gateway_cpu: int | None) -> tuple[int, set[int]] | None:
    """One CPU for the broker hosting the simulated drives, the rest for the gateway.

    :param allowed: the CPUs this process may run on.
    :param gateway_cpu: the gateway loop's own CPU (``loop.cpu``), never given to the broker.
    :return: ``(broker CPU, gateway CPUs)``, or ``None`` with fewer than two CPUs.
    """
    candidates = sorted(allowed - {gateway_cpu})
    if len(allowed) < 2 or not candidates:
        return None
    broker = candidates[-1]
    return broker, allowed - {broker}


def _configured_cpu(resolved_yaml: str) -> int | None:
    """``loop.cpu`` of the gateway's resolved configuration (validated already)."""
    document = yaml.safe_load(resolved_yaml)
    loop = document.get("loop") if isinstance(document, dict) else None
    cpu = loop.get("cpu") if isinstance(loop, dict) else None
    return cpu if isinstance(cpu, int) and not isinstance(cpu, bool) else None


class RigStartError(HilError, RuntimeError):
    """The broker or the simulated drives did not come up."""


class RealtimeRig:
    """Broker + simulated drives as child processes, for one run (a context manager).

    :param command: the argv prefix of the rig's CLI (``[python, "-m", "virtual_bus"]``).
    :param resolved_yaml: the gateway's resolved configuration (every default and override
        filled in); the drives process builds its rig from it.
    :param node_ids: the drives to wait for.
    :param start: where the plant's tool starts, m (the trajectory's first point).
    :param drives_in_broker: host the drives in the broker's process (default), else run them
        in a second child process as a client of the broker.
    :param priority: SCHED_FIFO priority of the broker, ``None`` for normal scheduling.
    :param spin: the broker's ``--spin``, s; ``None``: it sleeps to every event.
    :param pin_cpus: with the drives in the broker, give the broker a CPU of its own and the
        gateway's process (this thread and those it starts later) the others, until
        :meth:`stop` (:func:`split_cpus`; nothing with fewer than two CPUs).
    """

    def __init__(
        self,
        command: Sequence[str],
        resolved_yaml: str,
        node_ids: list[int],
        start: tuple[float, float],
        *,
        drives_in_broker: bool = True,
        priority: int | None = RIG_PRIORITY,
        spin: float | None = RIG_SPIN_S,
        pin_cpus: bool = True,
    ) -> None:
        self._command = list(command)
        self._nodes = node_ids
        self._start = start
        self._hosted = drives_in_broker
        self._priority = priority
        self._spin = spin
        self._pin = pin_cpus and drives_in_broker and hasattr(os, "sched_getaffinity")
        self._gateway_cpu = _configured_cpu(resolved_yaml)
        self._affinity_before: set[int] | None = None
        #: the broker can run while the gateway's loop spins: on a CPU of its own
        #: (:func:`split_cpus`), or free to use a second one. False (one CPU for everything):
        #: a loop that spins there starves it.
        self.beside_loop = False
        self._dir = tempfile.mkdtemp(prefix="psmc-hil-")
        self._config = Path(self._dir) / "config.yaml"
        self._config.write_text(resolved_yaml, encoding="utf-8")
        #: the broker's Unix socket: the python-can channel of the gateway's bus.
        self.socket = os.path.join(self._dir, "bus.sock")
        #: where the broker notes each time it fell behind its bus (``serve --behind-log``).
        self.behind_log = os.path.join(self._dir, _BEHIND_LOG)
        self._procs: list[subprocess.Popen[bytes]] = []
        self._broker: subprocess.Popen[bytes]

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
            [*self._command, *args],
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

    def _start_args(self) -> list[str]:
        return ["--start", repr(self._start[0]), repr(self._start[1])]

    def start_broker(self) -> None:
        """Start the broker (hosting the drives, by default) and wait for its socket.

        :raises RigStartError: it exited or its socket did not appear in time.
        """
        args = ["serve", "--socket", self.socket, "--behind-log", self.behind_log]
        if self._hosted:
            args += ["--drives", str(self._config), *self._start_args()]
        if self._priority is not None:
            # Its memory locked too: the drives' first SYNC after bring-up ran 3-5x slower.
            args += ["--priority", str(self._priority), "--mlockall"]
        if self._spin is not None:
            args += ["--spin", repr(self._spin)]
        split = split_cpus(os.sched_getaffinity(0), self._gateway_cpu) if self._pin else None
        if split is not None:
            broker_cpu, gateway_cpus = split
            args += ["--cpu", str(broker_cpu)]
            # A woken SCHED_FIFO broker on the gateway's CPU would preempt the loop there.
            self._affinity_before = os.sched_getaffinity(0)
            os.sched_setaffinity(0, gateway_cpus)
        self.beside_loop = split is not None or len(os.sched_getaffinity(0)) >= 2
        broker = self._spawn(*args)
        self._broker = broker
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
        """Make sure the simulated drives are on ``bus``.

        Hosted in the broker, they were powered up before its socket accepted anyone: nothing
        to wait for (the gateway's bring-up resets each node and waits for its boot-up).
        Otherwise: start the drives process and wait, on ``bus``, for each one's boot-up.

        :raises RigStartError: the broker or the drives process exited, or a drive stayed
            silent.
        """
        if self._hosted:
            if self._broker.poll() is not None:
                raise self._fail(self._broker, "the virtual bus broker")
            return
        drives = self._spawn(
            "drives", "--config", str(self._config), "--socket", self.socket,
            *self._start_args(),
        )
        waiting = {COB_HEARTBEAT + n for n in self._nodes}  # each one's boot-up
        deadline = time.monotonic() + _START_TIMEOUT_S
        while waiting:
            if drives.poll() is not None or time.monotonic() > deadline:
                raise self._fail(drives, "the simulated drives")
            msg = bus.recv(0.1)
            if msg is not None:
                waiting.discard(msg.arbitration_id)

    def stop(self) -> None:
        """Stop the child processes (drives first), give the gateway its CPUs back;
        idempotent."""
        if self._affinity_before is not None:
            os.sched_setaffinity(0, self._affinity_before)
            self._affinity_before = None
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
        for name in ("bus.sock", "config.yaml", _BEHIND_LOG):
            path = os.path.join(self._dir, name)
            if os.path.exists(path):
                os.unlink(path)
        if os.path.isdir(self._dir):
            os.rmdir(self._dir)
