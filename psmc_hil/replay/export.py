"""Export a log's raw CAN frames through python-can's own writers.

Formats: candump ``log`` (:class:`can.CanutilsLogWriter`), Vector ``asc``
(:class:`can.ASCWriter`) and ``blf`` (:class:`can.BLFWriter`), PEAK ``trc``
(:class:`can.TRCWriter`) and ``csv`` (:class:`can.CSVWriter`). Frames of both
directions are merged in time order; ``Message.is_rx`` keeps the direction
(written by log, asc, blf and trc; csv has no column for it), and
``Message.channel`` is the bus channel of the run (log writes the name; asc,
blf and trc take the number in it, e.g. ``can0`` → 1, ``rig0`` → 1).
Timestamps are the log times in seconds: wall-clock time from the run's real start, in
lockstep too (docs/mcap.md "Time"), so the asc ``Begin Triggerblock`` and the trc
``$STARTTIME`` headers carry the date of the run. The text formats can go to a stream
(``--export log -``: stdout, see :class:`KeepOpen`); blf needs a seekable file.
"""

from __future__ import annotations

import io
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import IO, Any

import can
import numpy as np

from psmc_hil.errors import HilError
from psmc_hil.replay.analysis import logged_config, section

#: Writer class per format name.
WRITERS: dict[str, type[can.io.generic.FileIOMessageWriter[Any]]] = {
    "log": can.CanutilsLogWriter,
    "asc": can.ASCWriter,
    "blf": can.BLFWriter,
    "trc": can.TRCWriter,
    "csv": can.CSVWriter,
}
#: Formats written as text (they can go to stdout).
TEXT_FORMATS = ("log", "asc", "trc", "csv")
#: Metadata record with the run's facts (may hold ``channel``).
RUN_RECORD = "psmc_hil.run"


class ExportError(HilError, ValueError):
    """The export format is unknown; the message lists the known ones."""


class KeepOpen(io.TextIOBase):
    """A text stream the python-can writers may "close": it only flushes the stream it
    wraps (stdout stays usable after ``writer.stop()``)."""

    def __init__(self, stream: IO[str]) -> None:
        super().__init__()
        self._stream = stream

    def writable(self) -> bool:
        return True

    def write(self, text: str) -> int:
        return self._stream.write(text)

    def flush(self) -> None:
        self._stream.flush()

    def close(self) -> None:
        self._stream.flush()


def channel_name(metadata: Mapping[str, Mapping[str, str]]) -> str | None:
    """The run's bus channel: ``psmc_hil.run`` ``channel``, else the config's ``bus.channel``."""
    channel = metadata.get(RUN_RECORD, {}).get("channel")
    if channel:
        return channel
    configured = section(logged_config(metadata), "bus").get("channel")
    return str(configured) if configured is not None else None


def messages(frames_rx: Any, frames_tx: Any, channel: str | None) -> Iterator[can.Message]:
    """Both directions' frames as python-can messages, in time order (rx first on ties).

    :param frames_rx: received frames (fields ``t_ns``, ``id``, ``is_rtr``,
        ``is_extended``, ``is_error``, ``dlc``, ``data``).
    :param frames_tx: sent frames, same fields.
    :param channel: ``Message.channel`` of every message.
    """
    columns = {
        name: np.concatenate([np.asarray(frames_rx[name]), np.asarray(frames_tx[name])])
        for name in ("t_ns", "id", "is_rtr", "is_extended", "is_error", "dlc")
    }
    data = np.concatenate(
        [np.asarray(frames_rx["data"], np.uint8), np.asarray(frames_tx["data"], np.uint8)]
    ).reshape(-1, 8)
    n_rx = len(np.asarray(frames_rx["t_ns"]))
    order = np.argsort(columns["t_ns"], kind="stable")
    t_ns = columns["t_ns"].astype(np.int64).tolist()
    ids = columns["id"].astype(np.int64).tolist()
    rtr = columns["is_rtr"].astype(bool).tolist()
    ext = columns["is_extended"].astype(bool).tolist()
    err = columns["is_error"].astype(bool).tolist()
    dlc = columns["dlc"].astype(np.int64).tolist()
    for k in order.tolist():
        length = min(dlc[k], 8)
        yield can.Message(
            timestamp=t_ns[k] / 1e9,
            arbitration_id=ids[k],
            is_extended_id=ext[k],
            is_remote_frame=rtr[k],
            is_error_frame=err[k],
            dlc=dlc[k],
            data=b"" if rtr[k] else bytes(data[k, :length]),
            is_rx=k < n_rx,
            channel=channel,
            check=False,
        )


def export_frames(log: Any, fmt: str, out: str | Path | IO[str]) -> int:
    """Write every frame of ``log`` to ``out`` in format ``fmt``.

    :param log: a ``LogData`` (``frames_rx``, ``frames_tx``, ``metadata``).
    :param fmt: one of :data:`WRITERS` (case-insensitive, a leading dot allowed).
    :param out: output path, or a text stream for the :data:`TEXT_FORMATS` (wrap one that
        must stay open in :class:`KeepOpen`).
    :returns: the number of frames written.
    :raises ExportError: unknown format.
    :raises OSError: the file cannot be written.
    """
    name = fmt.lower().lstrip(".")
    writer_class = WRITERS.get(name)
    if writer_class is None:
        raise ExportError(f"unknown export format {fmt!r}; use one of {', '.join(WRITERS)}")
    count = 0
    writer = writer_class(out)
    try:
        for msg in messages(log.frames_rx, log.frames_tx, channel_name(log.metadata)):
            writer.on_message_received(msg)
            count += 1
    finally:
        writer.stop()
    return count
