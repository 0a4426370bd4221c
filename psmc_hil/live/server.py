"""The Foxglove WebSocket server as a sink of the log (:mod:`psmc_hil.log.sinks`).

The server (foxglove-sdk, the ``live`` extra) advertises the log's channels with the same
topics, schemas (``ros2msg``) and encodings (``cdr``) as the MCAP file and publishes each
message with its MCAP log time. Opened by the log's writer, in its thread or process; never
blocks it: ``Channel.log`` hands the bytes to the SDK's own threads, which keep a bounded
backlog per client (the oldest message is dropped for a slow client), so what a client does
reaches neither the writer nor the loop; closing waits for a stalled client 1 s at most.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any

#: Messages the server buffers per client before it drops the oldest.
BACKLOG = 4096
#: How long closing waits for the server to stop, s.
STOP_WAIT_S = 1.0


@dataclass(frozen=True)
class FoxgloveServerSpec:
    """Where to serve: a picklable :class:`~psmc_hil.log.sinks.SinkSpec`.

    :param host: the address to bind (an address of this machine; 127.0.0.1 by default).
    :param port: the TCP port (a free one, chosen by :func:`psmc_hil.live.address.reserve`).
    :param name: the server's name, shown by Foxglove.
    """

    host: str
    port: int
    name: str = "psmc-hil"

    def open(self) -> FoxgloveServerSink:
        """Start the server.

        :raises ImportError: foxglove-sdk is not installed.
        :raises RuntimeError: the SDK could not bind ``host:port``.
        """
        return FoxgloveServerSink(self)


class FoxgloveServerSink:
    """A running server; its channels are created as the log announces them."""

    def __init__(self, spec: FoxgloveServerSpec) -> None:
        import foxglove

        self._foxglove = foxglove
        self._context = foxglove.Context()
        self._server = foxglove.start_server(
            name=spec.name,
            host=spec.host,
            port=spec.port,
            context=self._context,
            message_backlog_size=BACKLOG,
        )
        self._channels: dict[int, Any] = {}

    @property
    def port(self) -> int:
        """The port the server listens on."""
        return int(self._server.port)

    def channel(
        self,
        channel_id: int,
        topic: str,
        message_encoding: str,
        schema_name: str,
        schema_encoding: str,
        schema_data: bytes,
    ) -> None:
        """Advertise one of the log's channels."""
        fg = self._foxglove
        schema = fg.Schema(name=schema_name, encoding=schema_encoding, data=schema_data)
        self._channels[channel_id] = fg.Channel(
            topic, schema=schema, message_encoding=message_encoding, context=self._context
        )

    def message(self, channel_id: int, log_time_ns: int, data: bytes) -> None:
        """Publish one message to the clients subscribed to its channel (if any)."""
        self._channels[channel_id].log(data, log_time=log_time_ns)

    def close(self) -> None:
        """Unadvertise the channels and stop the server, waiting :data:`STOP_WAIT_S` at most.

        The SDK's stop waits until every client has taken its close frame, so a stalled client
        would hold it forever: it runs in a thread of its own, left behind (a daemon: the
        process's exit ends it) if it takes longer.
        """
        for channel in self._channels.values():
            channel.close()
        self._channels.clear()
        stopping = threading.Thread(target=self._server.stop, name="live-stop", daemon=True)
        stopping.start()
        stopping.join(STOP_WAIT_S)
