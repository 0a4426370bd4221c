"""The project's suite: ``tests/peer`` (python-can's and canopen's own tests against
``virtual_bus``) runs only when ``VIRTUAL_BUS_PEER_MODE`` names its mode (``tests/peer/README.md``;
``.ci/run`` runs it in each mode, each in its own pytest process)."""

from __future__ import annotations

import os
from pathlib import Path

_PEER = Path(__file__).resolve().parent / "peer"


def pytest_ignore_collect(collection_path: Path) -> bool | None:
    if collection_path == _PEER and not os.environ.get("VIRTUAL_BUS_PEER_MODE"):
        return True
    return None
