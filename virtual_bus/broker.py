"""Cross-process virtual CAN: a broker on a Unix stream socket and its client transport.

The broker runs one wall-clock :class:`~virtual_bus.medium.Medium`; every client is a port on it.
A client's frame is arbitrated, occupies the bus for its bit time and is delivered to every
other client with its end-of-frame timestamp (epoch ns). One thread does the sockets and the
medium's events (see :class:`Broker`), so a frame crosses the broker without a thread hand-off.
Nothing leaves the machine: the socket is created with owner-only permissions (0600).

Wire format, both directions: fixed-size little-endian records of :data:`RECORD_SIZE` bytes::

    magic  b"VB"  | version u8 | flags u8 | id u32 | dlc u8 | 3 zero bytes | data[8] | t_ns u64

``flags``: bit 0 extended id, bit 1 remote frame, bit 2 error frame (broker → client only),
bit 3 the client's own frame echoed back (broker → client only, ``is_rx`` false), bit 4 an
option record (client → broker only: ``id`` bit 0 = receive own frames, every other field
zero; python-can's ``receive_own_messages``).

``t_ns``: broker → client, the end of the frame in ns since the epoch; client → broker, the
client's ``CLOCK_MONOTONIC`` time of the send in ns (0: not given). The broker and its clients
share one machine (a Unix socket), so that is the broker's clock too: the frame enters
arbitration at its send, as at a CAN controller, not when the broker got round to reading it
(bounded, see :meth:`Medium.submit`).

A client that sends anything else (bad magic or version, unknown flags, dlc > 8, id out of
range, non-zero padding) is logged and disconnected; the others are not disturbed.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import math
import os
import select
import socket
import stat
import struct
import threading
import time
from typing import Final

import can

from cia402.frames import CAN_ERR_BUSOFF, CAN_ERR_RESTARTED
from virtual_bus.behind import BEHIND_NS, BehindLog
from virtual_bus.errors import VirtualBusInitializationError, VirtualBusOperationError
from virtual_bus.medium import Medium
from virtual_bus.port import Port

LOG = logging.getLogger(__name__)

MAGIC: Final = b"VB"
VERSION: Final = 1
FLAG_EXTENDED: Final = 0x01
FLAG_REMOTE: Final = 0x02
FLAG_ERROR: Final = 0x04
FLAG_OWN: Final = 0x08
FLAG_OPTION: Final = 0x10
#: ``id`` bit of an option record: echo the client's own frames back to it.
OPTION_RECEIVE_OWN: Final = 0x01
_RECORD: Final = struct.Struct("<2sBBIB3s8sQ")
RECORD_SIZE: Final = _RECORD.size
_T_NS: Final = struct.Struct("<Q")  # a record's last field
_T_NS_OFFSET: Final = RECORD_SIZE - _T_NS.size
_PAD: Final = b"\0\0\0"
_PR_SET_TIMERSLACK: Final = 29
_SELECT_FD_LIMIT: Final = 1024  # FD_SETSIZE: select() cannot watch a higher descriptor


class WireError(VirtualBusOperationError):
    """A record on the broker socket is malformed."""


def encode_record(msg: can.Message, t_ns: int, own: bool = False) -> bytes:
    """One wire record for ``msg`` with end-of-frame time ``t_ns`` (epoch ns, 0 from clients).

    :param own: broker → client: the client's own frame, echoed back (:data:`FLAG_OWN`).

    :raises WireError: a frame the wire cannot carry (FD, dlc > 8, id out of range).
    """
    limit = 0x1FFFFFFF if msg.is_extended_id else 0x7FF
    data = bytes(msg.data)
    if msg.is_fd or not 0 <= msg.dlc <= 8 or len(data) > 8:
        raise WireError("only CAN 2.0 frames with dlc 0..8 are carried")
    if not 0 <= msg.arbitration_id <= limit:
        raise WireError(f"id 0x{msg.arbitration_id:X} out of range")
    flags = ((FLAG_EXTENDED if msg.is_extended_id else 0) | (FLAG_REMOTE if msg.is_remote_frame
             else 0) | (FLAG_ERROR if msg.is_error_frame else 0) | (FLAG_OWN if own else 0))
    return _RECORD.pack(MAGIC, VERSION, flags, msg.arbitration_id, msg.dlc, _PAD,
                        data.ljust(8, b"\0"), t_ns)


def encode_option(receive_own: bool) -> bytes:
    """The option record a client sends first (:data:`FLAG_OPTION`)."""
    return _RECORD.pack(MAGIC, VERSION, FLAG_OPTION, OPTION_RECEIVE_OWN if receive_own else 0,
                        0, _PAD, bytes(8), 0)


def decode_option(record: bytes | bytearray | memoryview) -> bool | None:
    """``receive_own`` of an option record, ``None`` for any other record.

    :raises WireError: a malformed option record.
    """
    magic, version, flags, option, dlc, pad, data, t_ns = _RECORD.unpack(record)
    if not flags & FLAG_OPTION:
        return None
    if (magic != MAGIC or version != VERSION or flags != FLAG_OPTION
            or option & ~OPTION_RECEIVE_OWN or dlc or pad != _PAD or any(data) or t_ns):
        raise WireError("bad option record")
    return bool(option & OPTION_RECEIVE_OWN)


def decode_record(record: bytes | bytearray | memoryview, allow_error: bool) -> can.Message:
    """Parse and validate one frame record.

    :param record: at least :data:`RECORD_SIZE` bytes (the first record is read).
    :param allow_error: broker → client: accept the error-frame and own-frame flags.
    :return: the frame, ``timestamp`` = ``t_ns`` in s; ``is_rx`` false for an own frame.
    :raises WireError: with what is wrong.
    """
    magic, version, flags, can_id, dlc, pad, data, t_ns = _RECORD.unpack_from(record)
    if magic != MAGIC:
        raise WireError(f"bad magic {magic!r}")
    if version != VERSION:
        raise WireError(f"unsupported version {version}")
    allowed = FLAG_EXTENDED | FLAG_REMOTE | (FLAG_ERROR | FLAG_OWN if allow_error else 0)
    if flags & ~allowed:
        raise WireError(f"bad flags 0x{flags:02X}")
    if pad != _PAD:
        raise WireError("non-zero padding")
    if dlc > 8:
        raise WireError(f"dlc {dlc} > 8")
    extended = bool(flags & FLAG_EXTENDED)
    if can_id > (0x1FFFFFFF if extended else 0x7FF):
        raise WireError(f"id 0x{can_id:X} out of range")
    remote = bool(flags & FLAG_REMOTE)
    return can.Message(
        timestamp=t_ns / 1e9,
        arbitration_id=can_id,
        is_extended_id=extended,
        is_remote_frame=remote,
        is_error_frame=bool(flags & FLAG_ERROR),
        dlc=dlc,
        data=None if remote else data[:dlc],
        is_rx=not flags & FLAG_OWN,
    )


def _prepare_socket_path(path: str) -> None:
    """Refuse a non-socket path or a live broker; remove a stale socket file."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return
    if not stat.S_ISSOCK(st.st_mode):
        raise VirtualBusInitializationError(f"{path}: exists and is not a socket")
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        probe.connect(path)
    except (ConnectionRefusedError, FileNotFoundError):
        os.unlink(path)
        LOG.info("removed stale socket %s", path)
        return
    finally:
        probe.close()
    raise VirtualBusInitializationError(f"{path}: a broker is already serving this socket")


def listen_unix(path: str) -> socket.socket:
    """A listening Unix stream socket at ``path`` with permissions 0600.

    :raises VirtualBusInitializationError: path is not a socket, in use, or cannot be bound.
    """
    _prepare_socket_path(path)
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    old = os.umask(0o177)  # the socket file is born 0600: no window where others can connect
    try:
        sock.bind(path)
    except OSError as exc:
        sock.close()
        raise VirtualBusInitializationError(f"{path}: cannot bind: {exc.strerror}") from exc
    finally:
        os.umask(old)
    os.chmod(path, 0o600)
    sock.listen(16)
    sock.setblocking(False)
    return sock


class _Client:
    """One connection: its port on the medium and its byte buffers."""

    __slots__ = ("closed", "fd", "inbuf", "name", "outbuf", "port", "queued", "sock", "writing")

    def __init__(self, sock: socket.socket, name: str) -> None:
        self.sock = sock
        self.fd = sock.fileno()
        self.name = name
        self.inbuf = bytearray()
        self.outbuf = bytearray()
        self.closed = False
        self.queued = False  # in the broker's list of clients to flush after this wake-up
        self.writing = False  # watched for writing by select() (the socket was full)
        self.port: Port | None = None


def _fine_timer_slack() -> None:
    """Let the calling thread's timed waits end on time: timer slack 1 ns instead of Linux's
    default 50 µs (``prctl(PR_SET_TIMERSLACK)``, per thread). Elsewhere nothing changes."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_TIMERSLACK, 1, 0, 0, 0)


class Broker:
    """Serves one wall-clock medium to many clients over a Unix socket.

    One thread does everything: it waits in ``select()`` for the sockets or the medium's next
    event (a frame's end, a timer), whichever comes first, runs the medium's due events itself
    (:meth:`Medium.drive_externally`), so a frame read from a client enters arbitration in the
    same wake-up and a frame that ends is written to its receivers in the same wake-up, one
    ``send`` per client for all the records of that wake-up. No thread hand-off on the way.

    The medium is driven by the broker from construction on: close the broker before the
    medium.

    :param path: socket path to create.
    :param medium: a wall-clock medium (its faults apply to every client).
    :param max_backlog: bytes queued for a client that does not read before it is dropped.
    :param max_clients: connections served at once; more are refused.
    :param spin_ns: wake up this long before the medium's next event and poll until it is due
        (``select`` with no timeout) instead of sleeping through it: a thread woken from
        sleep starts tens of µs late on a virtual machine (about 30 µs here), a frame's end
        is then handled that late. 0 (default): always sleep. Costs up to ``spin_ns`` of
        CPU per event.
    :param behind: where to note each time the events due at a time were done, or a client's
        frame read, :data:`BEHIND_NS` or more after it (:mod:`virtual_bus.behind`); ``None``:
        not watched.
    :raises VirtualBusInitializationError: lockstep medium, the socket cannot be created, or
        this process already has descriptors beyond what ``select()`` can watch.
    """

    def __init__(self, path: str, medium: Medium, *, max_backlog: int = 1 << 20,
                 max_clients: int = 64, spin_ns: int = 0,
                 behind: BehindLog | None = None) -> None:
        if medium.clock != "wall":
            raise VirtualBusInitializationError("the broker needs a wall-clock medium")
        self.path = path
        self.medium = medium
        self._max_backlog = max_backlog
        self._max_clients = max_clients
        self._spin_ns = max(0, spin_ns)
        self._behind = behind
        self._started_ns = time.monotonic_ns()  # a client's send time before it is not one
        self._poll_from = 0  # poll_window(): monotonic ns
        self._poll_until = 0
        self._listener = listen_unix(path)
        self._inode = os.stat(path).st_ino
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._wake_lock = threading.Lock()
        self._wake_pending = False
        # select(): its timeout has µs resolution (epoll and poll round it up to whole ms).
        # The descriptors it watches: the listener, the wake-up and every client for reading,
        # clients with a full socket for writing.
        self._listen_fd = self._listener.fileno()
        self._wake_fd = self._wake_r.fileno()
        if max(self._listen_fd, self._wake_fd) >= _SELECT_FD_LIMIT:
            self._close_sockets()
            raise VirtualBusInitializationError(
                f"{path}: too many open files in this process for select()")
        self._read_fds = [self._listen_fd, self._wake_fd]
        self._write_fds: list[int] = []
        self._by_fd: dict[int, _Client] = {}
        self._clients: list[_Client] = []
        self._to_flush: list[_Client] = []
        self._last_msg: can.Message | None = None  # the frame last encoded by _deliver
        self._last_record = b""
        self._count = 0
        self._stop = False
        self._thread = threading.Thread(target=self._loop, name="broker", daemon=True)
        self._loop_ident: int | None = None
        medium.drive_externally(self._wakeup)

    def start(self) -> None:
        """Start serving (one thread)."""
        self._thread.start()

    @property
    def client_count(self) -> int:
        """Connected clients."""
        return len(self._clients)

    # -- medium side (the broker's thread, medium lock held) -------------------------------------

    def _deliver(self, client: _Client, msg: can.Message) -> None:
        """A frame for ``client``: queued, written after the medium's due events have run.

        The medium hands one message object per frame to every receiver: it is encoded once.
        """
        if client.closed:
            return
        if msg is not self._last_msg:
            self._last_msg = msg
            self._last_record = encode_record(msg, round(msg.timestamp * 1e9),
                                              own=not msg.is_rx)
        client.outbuf += self._last_record
        if not client.queued:
            client.queued = True
            self._to_flush.append(client)

    def _wakeup(self) -> None:
        """Make the loop look at the medium again (called when another thread adds an event,
        and by :meth:`close`); the loop's own thread runs the medium next anyway."""
        if threading.get_ident() == self._loop_ident and not self._stop:
            return
        with self._wake_lock:
            if self._wake_pending:
                return
            self._wake_pending = True
        with contextlib.suppress(BlockingIOError):
            self._wake_w.send(b"\0")

    def poll_window(self, start_ns: int, end_ns: int) -> None:
        """Between these ``time.monotonic_ns()`` times, poll the sockets instead of sleeping
        (a client's frame is expected then, e.g. the next SYNC; a sleeping thread would pick
        it up tens of µs late on a virtual machine). Replaces the previous window;
        ``(0, 0)`` clears it. Call it from the broker's thread (a device callback on its
        medium); from another thread it takes effect at the loop's next wake-up.
        """
        self._poll_from = start_ns
        self._poll_until = end_ns

    # -- the broker's thread ---------------------------------------------------------------------

    @property
    def serving(self) -> bool:
        """The broker's thread is running (False after :meth:`close` or a crash of the loop)."""
        return self._thread.is_alive()

    def _loop(self) -> None:
        try:
            self._serve_forever()
        except Exception:
            # Logged with its traceback; ``serving`` turns False, so the command exits and
            # its clients see the connection close instead of hanging.
            LOG.exception("broker loop failed; the broker stops")

    def _serve_forever(self) -> None:
        self._loop_ident = threading.get_ident()
        _fine_timer_slack()
        run_due = self.medium.run_due
        monotonic_ns = time.monotonic_ns
        by_fd = self._by_fd
        spin_ns = self._spin_ns
        behind = self._behind
        due: int | None = None  # the medium's next event, as of the last turn
        while not self._stop:
            next_ns = run_due()
            if self._to_flush:
                self._flush_queued()
            now = monotonic_ns()
            if behind is not None and due is not None and now - due >= BEHIND_NS:
                behind.note(due, now)  # the bus stood still that long (virtual_bus.behind)
            due = next_ns
            wait = None if next_ns is None else next_ns - now - spin_ns
            if self._poll_until > now:  # a poll window is open or ahead
                ahead = self._poll_from - now
                if wait is None or ahead < wait:
                    wait = ahead
            timeout = None if wait is None else max(0.0, wait / 1e9)
            readable, writable, _ = select.select(self._read_fds, self._write_fds, (), timeout)
            # What the clients sent is read before the events that fell due meanwhile run (at
            # the loop's top): each frame takes its place among them at its send time, so a
            # broker that was not run for a while replays that stretch of the bus in order
            # (Medium.submit) instead of pushing it into the time after.
            for fd in readable:
                client = by_fd.get(fd)
                if client is not None:
                    self._read(client)
                elif fd == self._listen_fd:
                    self._accept()
                elif fd == self._wake_fd:
                    # Drain first, then re-arm: a wake-up that comes in between sends a new
                    # byte, and the medium runs after this select in any case.
                    with contextlib.suppress(BlockingIOError):
                        while self._wake_r.recv(4096):
                            pass
                    with self._wake_lock:
                        self._wake_pending = False
            for fd in writable:
                client = by_fd.get(fd)
                if client is not None:
                    self._flush(client)

    def _accept(self) -> None:
        try:
            sock, _ = self._listener.accept()
        except BlockingIOError:
            return
        self._count += 1
        name = f"client{self._count}"
        with contextlib.suppress(OSError):
            pid = struct.unpack("3i", sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED,
                                                      struct.calcsize("3i")))[0]
            name += f"(pid {pid})"
        if len(self._clients) >= self._max_clients or sock.fileno() >= _SELECT_FD_LIMIT:
            LOG.warning("%s refused: %d clients connected", name, len(self._clients))
            sock.close()
            return
        sock.setblocking(False)
        client = _Client(sock, name)
        try:
            # fifo: a client is one socket, its frames go out in the order it sent them.
            client.port = Port(self.medium, lambda msg: self._deliver(client, msg), name=name,
                               fifo=True)
        except VirtualBusOperationError:
            sock.close()
            return
        self._clients.append(client)
        self._by_fd[client.fd] = client
        self._read_fds.append(client.fd)
        LOG.info("%s connected", name)

    def _read(self, client: _Client) -> None:
        try:
            data = client.sock.recv(65536)
        except BlockingIOError:
            return
        except OSError as exc:
            self._drop(client, f"receive failed: {exc}")
            return
        if not data:
            self._drop(client, "disconnected", warn=False)
            return
        buf = client.inbuf
        buf += data
        whole = len(buf) - len(buf) % RECORD_SIZE
        port = client.port
        assert port is not None
        view = memoryview(buf)
        try:
            for used in range(0, whole, RECORD_SIZE):
                with view[used:used + RECORD_SIZE] as record:
                    try:
                        # byte 3: the flags (an option record is rare: one per client)
                        option = decode_option(record) if record[3] & FLAG_OPTION else None
                        msg = None if option is not None else decode_record(record, False)
                    except WireError as exc:
                        self._drop(client, f"sent garbage ({exc})")
                        return
                if msg is None:
                    port.receive_own = bool(option)
                    continue
                sent_ns = _T_NS.unpack_from(buf, used + _T_NS_OFFSET)[0]
                if used == 0 and self._behind is not None:
                    self._note_waiting(sent_ns, self._behind)
                try:
                    port.send(msg, sent_ns)
                except VirtualBusOperationError as exc:
                    self._drop(client, f"frame refused ({exc})")
                    return
        finally:
            view.release()
        del buf[:whole]

    def _note_waiting(self, sent_ns: int, behind: BehindLog) -> None:
        """The oldest record just read was sent :data:`BEHIND_NS` or more ago: it was due on
        the bus then (its send time), and the broker's thread was not run meanwhile."""
        now = time.monotonic_ns()
        if sent_ns > self._started_ns and now - sent_ns >= BEHIND_NS:
            behind.note(sent_ns, now)

    def _flush_queued(self) -> None:
        queued = self._to_flush
        self._to_flush = []
        for client in queued:
            client.queued = False
            if not client.closed:
                self._flush(client)

    def _flush(self, client: _Client) -> None:
        out = client.outbuf
        try:
            sent = client.sock.send(out)
        except BlockingIOError:
            sent = 0
        except OSError as exc:
            self._drop(client, f"send failed: {exc}")
            return
        del out[:sent]
        backlog = len(out)
        if backlog > self._max_backlog:
            self._drop(client, f"not reading ({backlog} bytes queued)")
            return
        writing = backlog > 0
        if writing != client.writing:
            client.writing = writing
            if writing:
                self._write_fds.append(client.fd)
            else:
                self._write_fds.remove(client.fd)

    def _drop(self, client: _Client, why: str, warn: bool = True) -> None:
        if client.closed:
            return
        client.closed = True
        (LOG.warning if warn else LOG.info)("%s %s: disconnected", client.name, why)
        if client.port is not None:
            client.port.close()
        self._read_fds.remove(client.fd)
        if client.writing:
            self._write_fds.remove(client.fd)
        del self._by_fd[client.fd]
        client.sock.close()
        self._clients.remove(client)

    # -- shutdown --------------------------------------------------------------------------------

    def close(self) -> None:
        """Stop serving, disconnect everyone, remove the socket file; idempotent."""
        if self._stop:
            return
        self._stop = True
        self._wakeup()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        for client in list(self._clients):
            self._drop(client, "broker shutting down", warn=False)
        self._close_sockets()

    def _close_sockets(self) -> None:
        """The listener and the wake-up pair closed; the socket file removed if still ours."""
        self._listener.close()
        self._wake_r.close()
        self._wake_w.close()
        with contextlib.suppress(FileNotFoundError):
            if os.stat(self.path).st_ino == self._inode:
                os.unlink(self.path)


class BrokerClient:
    """Client transport of ``VirtualBus`` on a broker channel (single consumer, no thread).

    Tracks bus-off from the error frames it receives (``CAN_ERR_BUSOFF`` until
    ``CAN_ERR_RESTARTED``) and refuses to send meanwhile, as SocketCAN does.

    :param path: the broker's socket path.
    :param receive_own: have the broker echo this client's frames back (``is_rx`` false), at
        their end of frame, as SocketCAN's ``receive_own_messages``.
    :raises VirtualBusInitializationError: no broker at ``path``.
    """

    def __init__(self, path: str, receive_own: bool = False) -> None:
        self.path = path
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            self._sock.connect(path)
            if receive_own:
                self._sock.sendall(encode_option(True))
        except OSError as exc:
            self._sock.close()
            raise VirtualBusInitializationError(
                f"no virtual_bus broker at {path}: {exc.strerror or exc}") from exc
        self._fd = self._sock.fileno()
        self._poll = select.poll()
        self._poll.register(self._sock, select.POLLIN)
        self._buf = bytearray()
        self._send_lock = threading.Lock()
        self._closed = False
        self.bus_off = False

    def send(self, msg: can.Message) -> None:
        """Send one frame to the broker.

        :raises VirtualBusOperationError: closed, bus-off, a frame the wire cannot carry, the
            broker went away.
        """
        if self._closed:
            raise VirtualBusOperationError("bus is shut down")
        if self.bus_off:
            raise VirtualBusOperationError(f"broker bus {self.path} is bus-off")
        if msg.is_error_frame:
            raise VirtualBusOperationError("error frames cannot be sent")
        record = encode_record(msg, time.monotonic_ns())
        with self._send_lock:
            try:
                self._sock.sendall(record)
            except OSError as exc:
                raise VirtualBusOperationError(f"broker {self.path} gone: {exc}") from exc

    def recv(self, timeout: float | None) -> can.Message | None:
        """Next frame from the broker, waiting up to ``timeout`` s (``None`` = forever).

        A receive waiting when another thread closes the client returns ``None`` at the end of
        its timeout (at once without one), as in-process (:meth:`Medium.run_frames`). A
        record already buffered is returned without a system call; ``timeout`` 0 (a
        polling loop) costs one ``select`` when there is none.

        :raises VirtualBusOperationError: closed when called, broker gone, malformed record.
        """
        if self._closed:
            raise VirtualBusOperationError("bus is shut down")
        buf = self._buf
        if len(buf) < RECORD_SIZE:
            deadline = None if timeout is None else time.monotonic() + timeout
            while len(buf) < RECORD_SIZE:
                if not self._receive_more(deadline):
                    return None
        msg = decode_record(buf, allow_error=True)
        del buf[:RECORD_SIZE]
        if msg.is_error_frame:
            if msg.arbitration_id & CAN_ERR_BUSOFF:
                self.bus_off = True
            elif msg.arbitration_id & CAN_ERR_RESTARTED:
                self.bus_off = False
        msg.channel = self.path
        return msg

    def _receive_more(self, deadline: float | None) -> bool:
        """Wait until ``deadline`` (monotonic s, ``None``: forever) for bytes from the broker
        and append them to the buffer; False when the time is up (or the client was closed
        meanwhile: then at the deadline).

        :raises VirtualBusOperationError: broker gone.
        """
        if self._closed:
            self._closed_meanwhile(deadline)
            return False
        wait = None if deadline is None else max(0.0, deadline - time.monotonic())
        try:
            readable = self._wait_readable(wait)
        except (OSError, ValueError):
            if self._closed:
                self._closed_meanwhile(deadline)
                return False
            raise
        if not readable:
            # select() may end a little early: only a wait that reached its deadline is over
            return deadline is None or time.monotonic() < deadline
        try:
            data = self._sock.recv(65536)
        except OSError as exc:
            if self._closed:
                self._closed_meanwhile(deadline)
                return False
            raise VirtualBusOperationError(f"broker {self.path} gone: {exc}") from exc
        if not data:
            if self._closed:  # our own close() (SHUT_RDWR) ended the wait, not the broker
                self._closed_meanwhile(deadline)
                return False
            raise VirtualBusOperationError(f"broker {self.path} closed the connection")
        self._buf += data
        return True

    @staticmethod
    def _closed_meanwhile(deadline: float | None) -> None:
        """A receive that was waiting when the client closed: ``None`` when its timeout ends."""
        if deadline is not None:
            remaining = deadline - time.monotonic()
            if remaining > 0:
                time.sleep(remaining)

    def _wait_readable(self, timeout: float | None) -> bool:
        """Wait up to ``timeout`` s (``None``: forever) for data; True if there is some.

        ``select()`` ends a wait to the µs (a caller waiting for feedback until a deadline
        inside a 1 ms cycle needs that); ``poll()``, which rounds up to whole ms, serves a
        descriptor too high for ``select()``.
        """
        if self._fd < _SELECT_FD_LIMIT:
            return bool(select.select((self._fd,), (), (), timeout)[0])
        return bool(self._poll.poll(None if timeout is None else math.ceil(timeout * 1000)))

    def close(self) -> None:
        """Close the connection; idempotent."""
        if not self._closed:
            self._closed = True
            with contextlib.suppress(OSError):
                self._sock.shutdown(socket.SHUT_RDWR)
            self._sock.close()
