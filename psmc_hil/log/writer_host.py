"""Where the logger's :class:`~psmc_hil.log.writer_process.DiskWriter` runs: a process of its
own (:class:`ProcessHost`, the gateway's case) or a thread of the caller (:class:`ThreadHost`:
a stream to write, which cannot cross to another process, or a daemonic process, which may
not have children).

The process is a fork of a forkserver (``multiprocessing``'s "forkserver"; never a plain fork
of the threaded gateway) that preloads ``psmc_hil.log.writer_process`` once, so a run's writer
costs a fork, not an interpreter start (figures: docs/contracts.md "Log writer process").
Unlike a plain ``multiprocessing`` child it does not import the gateway's ``__main__`` again
(a script without a ``__main__`` guard would run twice, and the CLI would import everything):
:class:`_Popen` is CPython's forkserver launch (identical in 3.11 to 3.13) with the main
module left out of the preparation data; the writer needs only its own module.
:func:`start_server` starts the forkserver ahead: a real-time gateway calls it before it opens
the rig, so the forkserver (and the writer it starts) keeps every CPU of the process, not only
the loop's. Its start (about 0.3 s here) then overlaps the rig's; on two CPUs the time to the
first cycle did not shorten (``tools/bench_first_cycle.py``: 1.29 against 1.48 s, then 1.21
against 1.18 s). The ring reaches the writer as a
file descriptor sent with its arguments (:class:`RingFd`): it has no name in /dev/shm.
"""

from __future__ import annotations

import atexit
import contextlib
import io
import multiprocessing
import os
import threading
import weakref
from multiprocessing import forkserver, popen_forkserver, reduction, spawn, util
from multiprocessing.context import ForkServerProcess, set_spawning_popen
from typing import IO, Any, Final

from psmc_hil.errors import LogWriteError
from psmc_hil.log.ring import LocalQueue
from psmc_hil.log.writer_process import (
    DiskWriter,
    WriterResult,
    WriterSettings,
    inherited_fd,
    serve,
)

#: Seconds a writer may take to start (the first one in a process starts the forkserver).
START_TIMEOUT_S: Final = 120.0
#: A writer thread's longest idle wait, s: it holds the GIL only when woken, so it polls
#: seldom and the loop wakes it when it waits for it.
THREAD_POLL_S: Final = 0.002
_PRELOAD: Final = ["psmc_hil.log.writer_process"]
_hosts: weakref.WeakSet[ProcessHost] = weakref.WeakSet()


def can_fork_writer() -> bool:
    """Whether this process may start a writer process (a daemonic one may not; without a
    forkserver, as on Windows, the writer is a thread)."""
    return (
        not multiprocessing.current_process().daemon
        and "forkserver" in multiprocessing.get_all_start_methods()
    )


def start_server() -> None:
    """Start the forkserver of the writer processes now, if this process may have one (it
    then preloads the writer while the caller goes on). Idempotent; never raises: a
    forkserver that cannot start is reported when the writer starts."""
    if can_fork_writer():
        with contextlib.suppress(OSError):
            forkserver.ensure_running()


class RingFd:
    """The ring's file descriptor as a writer process's argument: pickled for the process
    being started, it is sent to it (with its pipe, the forkserver's way) and arrives as an
    ``int`` of that process (``writer_process.inherited_fd``).

    :param fd: the descriptor (this process keeps it and closes it).
    """

    def __init__(self, fd: int) -> None:
        self.fd = fd

    def __reduce__(self) -> tuple[Any, tuple[Any]]:
        return inherited_fd, (reduction.DupFd(self.fd),)


class _Popen(popen_forkserver.Popen):
    """The forkserver's launch without the main module (module docstring)."""

    def _launch(self, process_obj: Any) -> None:
        prep_data = spawn.get_preparation_data(process_obj._name)
        prep_data.pop("init_main_from_name", None)
        prep_data.pop("init_main_from_path", None)
        buf = io.BytesIO()
        set_spawning_popen(self)
        try:
            reduction.dump(prep_data, buf)
            reduction.dump(process_obj, buf)
        finally:
            set_spawning_popen(None)
        self.sentinel, w = forkserver.connect_to_new_process(self._fds)  # type: ignore[attr-defined]
        # the child's sentinel of its parent: a duplicate of the data pipe's write end
        parent_w = os.dup(w)
        self.finalizer = util.Finalize(
            self, util.close_fds, (parent_w, self.sentinel)  # type: ignore[attr-defined]
        )
        with open(w, "wb", closefd=True) as f:
            f.write(buf.getbuffer())
        self.pid = forkserver.read_signed(self.sentinel)


class _WriterProcess(ForkServerProcess):
    @staticmethod
    def _Popen(process_obj: Any) -> _Popen:
        return _Popen(process_obj)


# Read only when the forkserver starts: set early, so that a forkserver another part of the
# package starts (the sweep's pool) preloads the writer too.
if "forkserver" in multiprocessing.get_all_start_methods():
    multiprocessing.get_context("forkserver").set_forkserver_preload(_PRELOAD)


class ProcessHost:
    """The writer in its own process (``psmc_hil.log.writer_process.serve``).

    :raises LogWriteError: the process did not start, or the file could not be started.
    """

    def __init__(self, settings: WriterSettings, ring_fd: int, capacity: int) -> None:
        self._conn, child = multiprocessing.Pipe(duplex=True)
        self._process = _WriterProcess(
            target=serve,
            args=(settings, RingFd(ring_fd), capacity, child),
            name="psmc-hil-log-writer",
        )
        try:
            self._process.start()
        except Exception as exc:  # OSError, or a sink spec that does not pickle
            raise LogWriteError(
                f"cannot start the log writer process: {type(exc).__name__}: {exc}"
            ) from None
        finally:
            child.close()
        _hosts.add(self)
        reply = self._receive(START_TIMEOUT_S)
        if reply is None or reply[0] != "started":
            why = reply[1] if reply is not None else f"log writer process {self.how_it_ended()}"
            self._conn.close()
            self._process.join(10)
            raise LogWriteError(str(why))

    @property
    def pid(self) -> int | None:
        """The writer process's id."""
        return self._process.pid

    def wake(self) -> None:
        """Nothing: the writer process polls the ring (no system call on the loop's side)."""

    def alive(self) -> bool:
        """The writer process runs (one poll of its sentinel: not for every cycle)."""
        return self._process.is_alive()

    def how_it_ended(self) -> str:
        """``"exited with 1"``, ``"killed by signal 9"`` or ``"did not answer"``."""
        code = self._process.exitcode
        if code is None:
            return "did not answer"
        return f"killed by signal {-code}" if code < 0 else f"exited with {code}"

    def _receive(self, timeout: float) -> tuple[str, object] | None:
        """The next message from the writer, or None if it ended (or timed out) first."""
        waited = 0.0
        while waited < timeout:
            try:
                if self._conn.poll(0.05):
                    message: tuple[str, object] = self._conn.recv()
                    return message
            except (EOFError, OSError):
                return None
            if not self._process.is_alive():
                try:
                    if self._conn.poll(0):
                        late: tuple[str, object] = self._conn.recv()
                        return late
                except (EOFError, OSError):
                    pass
                return None
            waited += 0.05
        return None

    def finish(self) -> WriterResult | None:
        """Wait for the writer's result (after the close request); None if it died."""
        reply = self._receive(float("inf"))
        self._conn.close()
        self._process.join(30)
        if self._process.is_alive():  # it answered, so it only has to exit: never linger
            self._process.kill()
            self._process.join(5)
        _hosts.discard(self)
        if reply is None or reply[0] != "done" or not isinstance(reply[1], WriterResult):
            return None
        return reply[1]

    def abandon(self) -> None:
        """The gateway's process is exiting without a close: let the writer see its pipe end
        (it then finishes the file by itself, as after a ``kill -9``)."""
        self._conn.close()


class ThreadHost:
    """The writer in a thread of this process.

    :param settings: the file's settings. :param entries: the queue the logger puts into.
    :param stream: the stream to write when ``settings.path`` is None.

    :raises LogWriteError: the file could not be started.
    """

    def __init__(
        self, settings: WriterSettings, entries: LocalQueue, stream: IO[bytes] | None
    ) -> None:
        writer = DiskWriter(settings, entries, stream)
        self._result: WriterResult | None = None
        self._wake = threading.Event()

        def idle() -> None:
            self._wake.wait(THREAD_POLL_S)
            self._wake.clear()

        def run() -> None:
            self._result = writer.run(lambda: False, idle)

        self._thread = threading.Thread(target=run, name="mcap-writer", daemon=True)
        self._thread.start()

    pid = None

    def wake(self) -> None:
        """End the writer's idle wait now (the loop waits for it: lockstep, a full ring)."""
        self._wake.set()

    def alive(self) -> bool:
        """The writer thread runs."""
        return self._thread.is_alive()

    def how_it_ended(self) -> str:
        """Why the thread ended early (only a programming error can end it)."""
        return "thread ended"

    def finish(self) -> WriterResult | None:
        """Wait for the writer's result (after the close request)."""
        self._thread.join()
        return self._result


@atexit.register
def _abandon_all() -> None:
    # Registered after multiprocessing's own exit handler, so it runs before that one joins
    # the children: a writer still waiting for its close would otherwise keep exit waiting.
    for host in list(_hosts):
        host.abandon()
