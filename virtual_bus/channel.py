"""What a ``virtual_bus`` channel names: a broker's Unix socket or an in-process medium."""

from __future__ import annotations


def is_broker_channel(channel: object) -> bool:
    """True if ``channel`` names a broker's Unix socket (contains ``/`` or ends in ``.sock``)."""
    return isinstance(channel, str) and ("/" in channel or channel.endswith(".sock"))
