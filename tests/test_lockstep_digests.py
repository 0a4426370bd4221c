"""The lockstep logs of the shipped configurations keep their message data (issue 15).

``tests/data/lockstep_digests.json`` was taken with ``python tools/log_digest.py
configs/virtual.yaml configs/paper/A.yaml configs/paper/B.yaml configs/paper/C.yaml
configs/paper/D.yaml`` before the read → update → write cut. A change that alters what a
lockstep run logs (a frame, a state field, an event's text) fails here; if the change is
meant, take the digests again and say why in the commit message.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tools"))

from log_digest import run_and_digest  # noqa: E402

EXPECTED = json.loads((ROOT / "tests/data/lockstep_digests.json").read_text())


@pytest.mark.parametrize("config", sorted(EXPECTED))
def test_lockstep_message_data_is_unchanged(config: str) -> None:
    assert run_and_digest(str(ROOT / config), None) == EXPECTED[config]
