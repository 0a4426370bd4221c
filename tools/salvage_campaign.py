"""Campaign: a real lockstep log damaged many ways, read by the salvage and repaired.

Writes one log of the default virtual rig (``--duration`` s, or takes ``--log FILE``), then
for ``--count`` seeded variants (one flipped bit, a run of zeros, a cut, a cut plus a flip)
checks what ``psmc-hil replay`` promises (docs/mcap.md "What the reader says it lost"):

- reading never raises anything but ``LogReadError`` (the one-line error);
- a report that says complete has every message of the intact log;
- with an intact summary, messages read + messages missing = the summary's count per topic;
- ``--repair`` of every readable variant opens with mcap's seeking reader and holds exactly
  the messages the salvage read.

Prints the counts per kind of variant, the violations (none expected) and the median time per
variant. A small slice of this runs in tests/test_replay_repair.py.

Usage: ``python tools/salvage_campaign.py [--count 400] [--seed 1] [--duration 2] [--log FILE]``
"""

from __future__ import annotations

import argparse
import contextlib
import io
import random
import statistics
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import log_damage
from mcap.reader import make_reader

from psmc_hil.cli import main as psmc_hil_main
from psmc_hil.replay.reader import LogReadError, read_log
from psmc_hil.replay.repair import repair

ROOT = Path(__file__).resolve().parent.parent


def check(path: Path, full: dict[str, int], out: Path) -> list[str]:
    """The promises broken by one damaged file (empty: none)."""
    try:
        report = read_log(path).report
    except LogReadError:
        return []
    broken = []
    if report.complete and report.messages != full:
        broken.append("complete, but messages are missing")
    if report.summary_present:
        for topic, expected in report.expected_messages.items():
            got = report.messages.get(topic, 0) + report.messages_missing.get(topic, 0)
            if got != expected:
                broken.append(f"{topic}: read + missing = {got}, summary says {expected}")
    try:
        repair(path, out)
    except LogReadError:
        return broken
    with out.open("rb") as f:
        counts = Counter(ch.topic for _, ch, _ in make_reader(f).iter_messages())
    if dict(counts) != {t: n for t, n in report.messages.items() if n}:
        broken.append(f"repair holds {dict(counts)}, salvage read {report.messages}")
    return broken


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=400)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--duration", type=float, default=2.0)
    parser.add_argument("--log", type=Path, help="damage this log instead of a fresh run")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        source = args.log
        if source is None:
            source = folder / "run.mcap"
            config = ROOT / "configs" / "virtual.yaml"
            argv = ["run", "--config", str(config), "--virtual", "--duration",
                    str(args.duration), "--out", str(source)]  # fmt: skip
            with contextlib.redirect_stdout(io.StringIO()):
                if psmc_hil_main(argv) != 0:
                    raise SystemExit("the run failed")
        raw = source.read_bytes()
        full = read_log(source).report.messages
        rng = random.Random(args.seed)
        kinds: Counter[str] = Counter()
        violations: list[str] = []
        times = []
        for k in range(args.count):
            kind, data = log_damage.random_damage(raw, rng)
            kinds[kind] += 1
            path = folder / "damaged.mcap"
            path.write_bytes(data)
            start = time.perf_counter()
            for problem in check(path, full, folder / "repaired.mcap"):
                violations.append(f"variant {k} ({kind}): {problem}")
            times.append(time.perf_counter() - start)
    print(f"{args.count} variants of a {len(raw) / 1e6:.1f} MB log: {dict(sorted(kinds.items()))}")
    print(f"median {statistics.median(times) * 1e3:.0f} ms per variant (read + repair)")
    print(f"violations: {len(violations)}")
    for line in violations[:20]:
        print("  " + line)
    sys.exit(1 if violations else 0)


if __name__ == "__main__":
    main()
