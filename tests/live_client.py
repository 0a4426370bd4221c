"""A Foxglove WebSocket protocol client for the live view's tests (``websockets``, sync API).

It speaks what foxglove-sdk's server speaks: the JSON ops ``serverInfo``, ``advertise``,
``subscribe``, ``unsubscribe`` and binary message data frames (opcode 0x01, u32 subscription
id, u64 log time ns, then the message's bytes). foxglove-sdk ≥ 0.30 names the subprotocol
``foxglove.sdk.v1``; earlier servers ``foxglove.websocket.v1``: the client offers both.
"""

from __future__ import annotations

import json
import socket
import struct
import time
from dataclasses import dataclass
from typing import Any
from urllib.parse import urlsplit

from websockets.exceptions import ConnectionClosed, WebSocketException
from websockets.sync.client import ClientConnection, connect

SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
OP_MESSAGE_DATA = 0x01
_HEADER = struct.Struct("<BIQ")


@dataclass(frozen=True)
class Message:
    """One binary message data frame."""

    subscription: int
    log_time_ns: int
    data: bytes


class LiveClient:
    """A connected client (a context manager): the server's info and the channels it
    advertised, by topic."""

    def __init__(self, url: str, attempts: int = 200, receive_buffer: int = 0) -> None:
        self.ws = _connect(url, attempts, receive_buffer)
        self.info: dict[str, Any] = {}
        self.channels: dict[str, dict[str, Any]] = {}

    def read_advertisements(self, topics: int) -> None:
        """Read until ``serverInfo`` and ``topics`` channels have come."""
        while not self.info or len(self.channels) < topics:
            frame = self.ws.recv(timeout=60)
            assert isinstance(frame, str), "a binary frame before any subscription"
            op = json.loads(frame)
            if op["op"] == "serverInfo":
                self.info = op
            elif op["op"] == "advertise":
                self.channels.update({c["topic"]: c for c in op["channels"]})

    def subscribe(self, topics: list[str]) -> dict[int, str]:
        """Subscribe to ``topics``; returns {subscription id: topic}."""
        subs = {i + 1: topic for i, topic in enumerate(topics)}
        self.ws.send(json.dumps({
            "op": "subscribe",
            "subscriptions": [
                {"id": i, "channelId": self.channels[t]["id"]} for i, t in subs.items()
            ],
        }))
        return subs

    def messages(self, count: int) -> list[Message]:
        """The next ``count`` message data frames (other ops skipped)."""
        out: list[Message] = []
        while len(out) < count:
            frame = self.ws.recv(timeout=60)
            if isinstance(frame, bytes):
                op, sub, t_ns = _HEADER.unpack_from(frame)
                assert op == OP_MESSAGE_DATA, op
                out.append(Message(sub, t_ns, frame[_HEADER.size:]))
        return out

    def drain(self) -> int:
        """Message data frames until the server ends the connection."""
        count = 0
        try:
            while True:
                count += isinstance(self.ws.recv(timeout=60), bytes)
        except ConnectionClosed:
            return count

    def __enter__(self) -> LiveClient:
        self.ws.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        self.ws.close()


def _connect(url: str, attempts: int, receive_buffer: int) -> ClientConnection:
    """The server binds where the log is written, just after the address is printed: retry.

    :param receive_buffer: the socket's SO_RCVBUF, bytes (a small one makes a client that
        does not read stall the server's sends quickly); 0: the system's.
    """
    host, port = urlsplit(url).hostname, urlsplit(url).port
    for attempt in range(attempts):
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        if receive_buffer:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, receive_buffer)
        try:
            sock.connect((host, port))
            return connect(
                url, sock=sock, subprotocols=list(SUBPROTOCOLS), open_timeout=30,
                ping_interval=None,  # a stalled test client must not time itself out
            )
        except (OSError, WebSocketException):
            sock.close()
            if attempt == attempts - 1:
                raise
            time.sleep(0.05)
    raise AssertionError("unreachable")
