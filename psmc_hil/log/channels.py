"""The log's channels (fixed ids, so files of identical runs are identical) and the one
record the writer builds itself, an ``/events`` message.

One definition for both sides of the logger: the loop's process packs records for these
channel ids (``psmc_hil.log.writer``), the writer's process registers them in the file
(``psmc_hil.log.writer_process``).
"""

from __future__ import annotations

from typing import Final

from psmc_hil.log import schemas
from psmc_hil.log.cdr import OPCODE_MESSAGE, RECORD_PREFIX_SIZE, CdrError, encode_log

#: Channel ids, in registration order.
CHANNEL_RX: Final = 1
CHANNEL_TX: Final = 2
CHANNEL_STATE: Final = 3
CHANNEL_EVENTS: Final = 4
#: channel id → (topic, schema name).
CHANNELS: Final = {
    CHANNEL_RX: (schemas.TOPIC_CAN_RX, schemas.FRAME_SCHEMA),
    CHANNEL_TX: (schemas.TOPIC_CAN_TX, schemas.FRAME_SCHEMA),
    CHANNEL_STATE: (schemas.TOPIC_STATE, schemas.CYCLE_STATE_SCHEMA),
    CHANNEL_EVENTS: (schemas.TOPIC_EVENTS, schemas.LOG_SCHEMA),
}
#: channel id → topic.
TOPICS: Final = {channel_id: topic for channel_id, (topic, _schema) in CHANNELS.items()}
#: Byte columns of a Message record's sequence number (after opcode, length, channel id).
SEQUENCE_COLUMNS: Final = slice(11, 15)


def event_record(seq: int, t_ns: int, level: int, name: str, text: str) -> bytes:
    """A complete MCAP Message record of ``/events`` (``rcl_interfaces/msg/Log``).

    :raises CdrError: a value out of its type's range.
    """
    payload = encode_log(t_ns, level, name, text)
    prefix = bytes([OPCODE_MESSAGE]) + (RECORD_PREFIX_SIZE - 9 + len(payload)).to_bytes(8, "little")
    prefix += CHANNEL_EVENTS.to_bytes(2, "little") + seq.to_bytes(4, "little")
    try:
        prefix += t_ns.to_bytes(8, "little") * 2
    except OverflowError as exc:
        raise CdrError(f"event time {t_ns} ns out of range") from exc
    return prefix + payload
