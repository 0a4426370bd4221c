"""Digest of a lockstep log's message data, per topic: the "same message data" check.

``python tools/log_digest.py CONFIG [CONFIG ...] [--duration S]`` runs each configuration in
lockstep (``psmc-hil run --virtual``) into a temporary folder and prints one JSON object per
configuration: the SHA-256 of each topic's message data in log order, and the message count.
Log times are left out (lockstep logs place them at the run's real start), and so is metadata
(it records the start time and the host). Two builds whose digests are equal logged the same
bytes; ``tests/data/lockstep_digests.json`` holds the digests the refactors must keep.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from mcap.reader import make_reader


def digest_log(path: Path) -> dict[str, dict[str, object]]:
    """``{topic: {"sha256": hex, "messages": n}}`` over the message data of ``path``."""
    hashes: dict[str, hashlib._Hash] = {}
    counts: dict[str, int] = {}
    with path.open("rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            topic = channel.topic
            h = hashes.setdefault(topic, hashlib.sha256())
            h.update(len(message.data).to_bytes(4, "little"))
            h.update(message.data)
            counts[topic] = counts.get(topic, 0) + 1
    return {t: {"sha256": hashes[t].hexdigest(), "messages": counts[t]} for t in sorted(hashes)}


def run_and_digest(config: str, duration: float | None) -> dict[str, dict[str, object]]:
    """Run ``config`` in lockstep and digest its log."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run.mcap"
        cmd = [sys.executable, "-m", "psmc_hil", "run", "--virtual", "--config", config,
               "--out", str(out), "-q"]
        if duration is not None:
            cmd += ["--duration", str(duration)]
        subprocess.run(cmd, check=False, capture_output=True)
        return digest_log(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("configs", nargs="+")
    parser.add_argument("--duration", type=float, default=None)
    args = parser.parse_args()
    result = {c: run_and_digest(c, args.duration) for c in args.configs}
    print(json.dumps(result, indent=1, sort_keys=True))


if __name__ == "__main__":
    main()
