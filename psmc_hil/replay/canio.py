"""python-can log plug-in for the gateway's MCAP files (suffix ``.mcap``).

Registered through the entry points ``can.io.message_reader`` and
``can.io.message_writer`` (see pyproject.toml), so python-can's own tools read
and write the CAN topics of a psmc-hil log:

- ``can.LogReader("run.mcap")`` and ``python -m can.player run.mcap`` iterate
  the frames of ``/can/rx`` and ``/can/tx`` merged in time order (the gateway
  writes them in separate chunks), ``is_rx`` from the topic, ``channel`` the
  run's bus channel, ``timestamp`` = log time in s;
- ``can.Logger("out.mcap")`` and ``python -m can.logger -f out.mcap`` write a
  log in the gateway's schema through :class:`psmc_hil.log.writer.McapLogger`
  (received frames on ``/can/rx``, sent ones on ``/can/tx``), which
  ``psmc-hil replay`` and Foxglove read.

The reader goes through ``psmc_hil.replay.reader``: a truncated file
(``kill -9``) gives every frame that was written, and the frames are held as
numpy rows (25 bytes each) while the messages are made one at a time.
Compressed ``.mcap.gz`` is refused by python-can itself (MCAP compresses its
chunks already).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any, BinaryIO

import can
from can.io.generic import MessageReader, MessageWriter

from psmc_hil.log import schemas
from psmc_hil.log.writer import McapLogger
from psmc_hil.replay.export import channel_name, messages
from psmc_hil.replay.reader import read_log

_logger = logging.getLogger(__name__)
#: Channel name written when neither ``channel=`` nor the first message gives one.
DEFAULT_CHANNEL = "can0"


class McapFrameReader(MessageReader):
    """Iterate the CAN frames of an MCAP log as :class:`can.Message`, in time order.

    The log is read at construction with :func:`psmc_hil.replay.reader.read_log`
    (salvaging a truncated or damaged file; what was lost is logged as a warning);
    the messages are built one at a time while iterating.

    :param file: path of the ``.mcap`` file.
    :param kwargs: ignored (python-can passes its own options to every reader).
    :raises LogReadError: the file is missing, unreadable or not MCAP (a ``ValueError``).
    """

    def __init__(self, file: str | os.PathLike[str], **kwargs: Any) -> None:
        self._log = read_log(file)
        report = self._log.report
        if not report.complete:
            _logger.warning("%s: %s", os.fspath(file), report.describe())

    def __iter__(self) -> Iterator[can.Message]:
        log = self._log
        return messages(log.frames_rx, log.frames_tx, channel_name(log.metadata))

    def stop(self) -> None:
        """Nothing to release: the file was closed after reading."""


def _channel_name(channel: object) -> str | None:
    """A message's channel as a name; a number n becomes ``can<n>`` (as python-can's
    candump writer does)."""
    if isinstance(channel, str) and channel:
        return channel
    if isinstance(channel, int) and not isinstance(channel, bool):
        return f"can{channel}"
    return None


class McapFrameWriter(MessageWriter):
    """Write received/sent frames to an MCAP log in the gateway's schema.

    The file is created at once (so a bad path fails here); the log's header
    ``frame_id`` is ``channel`` if given, else the first message's channel (a
    number n as ``can<n>``), else :data:`DEFAULT_CHANNEL`. Frames with ``is_rx``
    go to ``/can/rx``, the others to ``/can/tx``; log time =
    ``round(timestamp · 1e9)`` ns (a message without a timestamp, or one before
    the previous, gets the previous time).

    :param file: path of the ``.mcap`` file to create, or a binary stream opened for
        writing (left open by :meth:`stop`).
    :param channel: the CAN channel name to record.
    :param append: must be false: an MCAP file cannot be appended to.
    :param kwargs: ignored (python-can passes its own options to every writer).
    :raises ValueError: ``append`` is true.
    :raises OSError: the file cannot be created.
    """

    def __init__(
        self, file: Any, channel: str | None = None, append: bool = False, **kwargs: Any
    ) -> None:
        if append:
            raise ValueError("an MCAP log cannot be appended to; write a new file")
        if isinstance(file, str | Path):
            self._file: BinaryIO = Path(file).open("wb")  # noqa: SIM115 - closed in stop()
            self._owns = True
        else:
            self._file = file
            self._owns = False
        self._channel = channel
        self._log: McapLogger | None = None
        self._last_ns = 0
        self._stopped = False

    def _open(self, channel: str) -> McapLogger:
        self._log = McapLogger(
            self._file,
            n=1,
            m=1,
            channel_name=channel,
            mode="lockstep",
            metadata={
                schemas.METADATA_RUN: {
                    "channel": channel,
                    "clock": "python-can",
                    "writer": "can.io",
                }
            },
        )
        return self._log

    def on_message_received(self, msg: can.Message) -> None:
        """Log one frame (python-can listener interface)."""
        if self._stopped:
            return
        log = self._log
        if log is None:
            log = self._open(self._channel or _channel_name(msg.channel) or DEFAULT_CHANNEL)
        t_ns = round(msg.timestamp * 1e9) if msg.timestamp else self._last_ns
        t_ns = max(t_ns, self._last_ns)
        self._last_ns = t_ns
        log.frame("rx" if msg.is_rx else "tx", msg, t_ns)

    def stop(self) -> None:
        """Finish the log (summary and footer) and close the file. Idempotent."""
        if self._stopped:
            return
        self._stopped = True
        log = self._log or self._open(self._channel or DEFAULT_CHANNEL)
        stats = log.close()
        for error in stats.errors:
            _logger.error("%s", error)
        if self._owns:
            self._file.close()
