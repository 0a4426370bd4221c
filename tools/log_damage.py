"""Damaged copies of a log: the hostile files of tests/test_replay_repair.py and of
tools/salvage_campaign.py, each kind of damage defined once."""

from __future__ import annotations

import random

#: The first 8 bytes are the MCAP magic: damage after it, so the file is still taken for an MCAP.
MAGIC_SIZE = 8


def flip(raw: bytes, where: int, bit: int) -> bytes:
    """``raw`` with bit ``bit`` of byte ``where`` inverted."""
    data = bytearray(raw)
    data[where] ^= 1 << bit
    return bytes(data)


def cut(raw: bytes, at: int) -> bytes:
    """The first ``at`` bytes of ``raw`` (a file torn at ``at``)."""
    return raw[:at]


def zeros(raw: bytes, where: int, size: int) -> bytes:
    """``raw`` with up to ``size`` bytes from ``where`` zeroed (a lost page)."""
    data = bytearray(raw)
    size = min(size, len(raw) - where)
    data[where : where + size] = bytes(size)
    return bytes(data)


def random_flip(raw: bytes, rng: random.Random) -> tuple[str, bytes]:
    """One bit flipped after the magic, and where."""
    where = rng.randrange(MAGIC_SIZE, len(raw))
    return f"flip at {where}", flip(raw, where, rng.randrange(8))


def random_cut(raw: bytes, rng: random.Random) -> tuple[str, bytes]:
    """``raw`` torn at a random length, and where."""
    at = rng.randrange(1, len(raw))
    return f"cut at {at}", cut(raw, at)


def random_zeros(raw: bytes, rng: random.Random, max_size: int = 8192) -> tuple[str, bytes]:
    """A random run of up to ``max_size`` zero bytes after the magic, and where."""
    where, size = rng.randrange(MAGIC_SIZE, len(raw)), rng.randrange(1, max_size)
    return f"{size} zeros at {where}", zeros(raw, where, size)


def random_damage(raw: bytes, rng: random.Random) -> tuple[str, bytes]:
    """One damaged copy of ``raw`` (a flip, zeros, a cut, or a cut then a flip) and its kind."""
    kind = rng.choice(("flip", "zeros", "cut", "cut+flip"))
    if kind == "flip":
        return kind, random_flip(raw, rng)[1]
    if kind == "zeros":
        return kind, random_zeros(raw, rng)[1]
    torn = random_cut(raw, rng)[1]
    if kind == "cut+flip" and len(torn) > MAGIC_SIZE:
        torn = random_flip(torn, rng)[1]
    return kind, torn
