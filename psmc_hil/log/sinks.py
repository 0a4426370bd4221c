"""Where the log's messages go besides the MCAP file: the seam of the live view (DESIGN.md
"Live view").

The logger's writer (the side that owns the file, off the loop) opens each :class:`SinkSpec`
once when it starts, announces every channel of the log to the sink, then hands it every message
it writes: the same topic, schema, encoding and data bytes as in the MCAP, at the same log time.
A spec is a small picklable description (the writer may run in another process); the sink it
opens lives where the writer lives. A sink must not block: it is called between file writes.
A sink that raises is closed and dropped; the log goes on.
"""

from __future__ import annotations

from typing import Protocol


class RecordSink(Protocol):
    """A consumer of the log's channels and messages, called by the writer only."""

    def channel(
        self,
        channel_id: int,
        topic: str,
        message_encoding: str,
        schema_name: str,
        schema_encoding: str,
        schema_data: bytes,
    ) -> None:
        """A channel of the log (called for each channel before its first message)."""

    def message(self, channel_id: int, log_time_ns: int, data: bytes) -> None:
        """One message: its channel, its MCAP ``log_time`` and its serialized data."""

    def close(self) -> None:
        """The log has ended (or the sink failed): release what the sink holds."""


class SinkSpec(Protocol):
    """A picklable description of a sink, opened where the log is written."""

    def open(self) -> RecordSink:
        """Start the sink (e.g. bind the live view's server socket)."""
