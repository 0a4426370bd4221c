"""Sinks for the logger's tests (psmc_hil.log.sinks): they run where the writer runs (its
process), so they report by appending pickled calls to a file the test reads."""

from __future__ import annotations

import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Any


def calls(path: Path) -> list[tuple[Any, ...]]:
    """Every call a sink recorded at ``path``, in order."""
    out: list[tuple[Any, ...]] = []
    if not path.exists():
        return out
    with path.open("rb") as f:
        while True:
            try:
                out.append(pickle.load(f))
            except EOFError:
                return out


class _Recording:
    def __init__(self, path: str, fail_after: int | None) -> None:
        self._file = open(path, "ab")  # noqa: SIM115 - closed by close()
        self._left = fail_after

    def _record(self, *call: Any) -> None:
        pickle.dump(call, self._file)
        self._file.flush()

    def channel(self, *args: Any) -> None:
        self._record("channel", *args)

    def message(self, channel_id: int, log_time_ns: int, data: bytes) -> None:
        if self._left is not None:
            if self._left == 0:
                raise RuntimeError("sink broke")
            self._left -= 1
        self._record("message", channel_id, log_time_ns, data)

    def close(self) -> None:
        self._record("close")
        self._file.close()


@dataclass(frozen=True)
class RecordingSpec:
    """Opens a sink that records every call to ``path``; it raises on the message after
    ``fail_after`` messages (None: never)."""

    path: str
    fail_after: int | None = None

    def open(self) -> _Recording:
        return _Recording(self.path, self.fail_after)
