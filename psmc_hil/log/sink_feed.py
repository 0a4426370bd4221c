"""The writer's side of the sinks (:mod:`psmc_hil.log.sinks`): open, announce, feed, close.

One :class:`SinkFeed` per log, used only by the side that writes the file. A sink that raises
(on open or later) is closed and dropped, its error noted; the log and the other sinks go on.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence

from psmc_hil.log.sinks import RecordSink, SinkSpec

#: (channel id, topic, message encoding, schema name, schema encoding, schema data)
ChannelInfo = tuple[int, str, str, str, str, bytes]


class SinkFeed:
    """The open sinks of one log.

    :param specs: the sinks to open (in the writer's thread or process).
    :param channels: every channel of the log, announced to each sink once it is open.
    :param note_error: takes one line per sink that failed (the log's error list).
    """

    def __init__(
        self,
        specs: Sequence[SinkSpec],
        channels: Iterable[ChannelInfo],
        note_error: Callable[[str], None],
    ) -> None:
        self._note_error = note_error
        self._sinks: list[RecordSink] = []
        announced = tuple(channels)
        for spec in specs:
            try:
                sink = spec.open()
            except Exception as exc:  # any: a sink must never stop the log
                note_error(f"sink {spec!r} not opened: {_describe(exc)}")
                continue
            self._sinks.append(sink)
            for info in announced:
                if not self._call(sink, sink.channel, *info):
                    break

    def __bool__(self) -> bool:
        return bool(self._sinks)

    def message(self, channel_id: int, log_time_ns: int, data: bytes) -> None:
        """Hand one message (the record's data, its MCAP log time) to every open sink."""
        for sink in tuple(self._sinks):
            self._call(sink, sink.message, channel_id, log_time_ns, data)

    def close(self) -> None:
        """Close every open sink (errors noted, not raised)."""
        sinks, self._sinks = self._sinks, []
        for sink in sinks:
            try:
                sink.close()
            except Exception as exc:  # any: the log is being finished
                self._note_error(f"sink {type(sink).__name__} did not close: {_describe(exc)}")

    def _call(self, sink: RecordSink, method: Callable[..., None], *args: object) -> bool:
        try:
            method(*args)
        except Exception as exc:  # any: drop the sink, keep the log
            name = type(sink).__name__
            self._note_error(f"sink {name} dropped: {_describe(exc)}")
            self._sinks.remove(sink)
            try:
                sink.close()
            except Exception as close_exc:
                self._note_error(f"sink {name} did not close: {_describe(close_exc)}")
            return False
        return True


def _describe(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"
