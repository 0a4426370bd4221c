"""Randomised fault campaign on the lockstep rig: the safe stop's promises over many seeds.

Each run takes ``configs/virtual.yaml`` with a seeded random mix of faults (bus: drop, delay,
corrupt, bus-off, babble; drives: power cut, silent node, encoder glitch, overtemperature;
plant: walls, forces) and asserts, from the run's exit code and its MCAP log:

- the exit code is 0 or 3;
- the log reads back completely (summary present, no bad chunk);
- no RPDO1 target torque beyond the joint's limit (0x6072's ‰, from ``psmc_hil.drives``);
- the last controlword sent to every drive disables it (``psmc_hil.stop_check``), except a
  drive the stop reported unreachable (the bus never took a frame within the stop's bound).

Usage::

    python tools/fault_campaign.py [--runs 200] [--seed 0] [--duration 1.5] [--out DIR]

Prints one line per violation and the counts; exits 1 when any run violated a rule.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import random
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
VIRTUAL = ROOT / "configs" / "virtual.yaml"
NODES = (1, 2)
#: medium time of the scenario's first cycle, roughly (bring-up takes a few ms), s
_START = 0.05


def _bus_fault(rng: random.Random, duration: float) -> str:
    start = round(rng.uniform(_START, _START + duration), 4)
    end = round(start + rng.uniform(0.001, 0.4), 4)
    node = rng.choice(NODES)
    kind = rng.choice(("drop", "delay", "corrupt", "bus_off", "babble"))
    if kind in ("drop", "corrupt"):
        ids = rng.choice(
            [[0x180 + node], [0x580 + node], [0x700 + node], [0x200 + node], [0x080]]
        )
        p = rng.choice((0.1, 0.5, 1.0))
        return f"{{kind: {kind}, ids: {ids}, probability: {p}, start: {start}, end: {end}}}"
    if kind == "delay":
        delay = rng.choice((0.0001, 0.0004, 0.002))
        return f"{{kind: delay, ids: [{0x180 + node}], delay: {delay}, start: {start}, end: {end}}}"
    if kind == "bus_off":
        end = round(start + rng.choice((0.0006, 0.005, 0.05, 0.3)), 4)
        return f"{{kind: bus_off, start: {start}, end: {end}}}"
    rate = rng.choice(("", ", rate: 2000.0", ", rate: 200.0"))
    return f"{{kind: babble, id: {rng.choice((0x001, 0x7F0))}, start: {start}, end: {end}{rate}}}"


def _event(rng: random.Random, duration: float) -> str:
    start = round(rng.uniform(0.0, duration - 0.2), 3)
    end = round(start + rng.uniform(0.02, 0.6), 3)
    joint = rng.choice((0, 1))
    kind = rng.choice(
        ("power_cut", "silent", "encoder_glitch", "overtemperature", "wall", "force")
    )
    if kind == "power_cut":
        mode = rng.choice(("voltage", "undervoltage"))
        return f"{{kind: power_cut, start: {start}, end: {end}, mode: {mode}, joint: {joint}}}"
    if kind == "silent":
        end = rng.choice((end, 100.0))
        return f"{{kind: silent, start: {start}, end: {end}, joint: {joint}}}"
    if kind == "encoder_glitch":
        increments = rng.choice((50, 5000, 5_000_000))
        return f"{{kind: encoder_glitch, start: {start}, increments: {increments}, joint: {joint}}}"
    if kind == "overtemperature":
        return f"{{kind: overtemperature, start: {start}, end: {end}, joint: {joint}}}"
    if kind == "wall":
        y = round(rng.uniform(0.25, 0.35), 3)
        return f"{{kind: wall, point: [0.0, {y}], normal: [0.0, -1.0], start: {start}}}"
    fx, fy = round(rng.uniform(-40, 40), 1), round(rng.uniform(-40, 40), 1)
    return f"{{kind: force, start: {start}, end: {end}, force: [{fx}, {fy}]}}"


def scenario_body(seed: int, duration: float) -> str:
    """The YAML (after ``base:``) of run ``seed``: 1–3 drive/plant events, 0–3 bus faults."""
    rng = random.Random(seed)
    events = [_event(rng, duration) for _ in range(rng.randint(1, 3))]
    faults = [_bus_fault(rng, duration) for _ in range(rng.randint(0, 3))]
    body = f"scenario:\n  seed: {seed}\n  t0: -0.2\n  events:\n"
    body += "".join(f"    - {e}\n" for e in events)
    if faults:
        body += "rig:\n  bus_faults:\n" + "".join(f"    - {f}\n" for f in faults)
    return body


@dataclass
class Outcome:
    """One run: its exit code, whether it safe-stopped, and what it violated."""

    seed: int
    code: int
    safe_stop: bool
    violations: list[str] = field(default_factory=list)
    unreachable: list[int] = field(default_factory=list)


def check_log(out: Path, code: int, seed: int) -> Outcome:
    """The campaign's rules for one finished run (see the module docstring)."""
    from drivers.cia402.units import JointUnits
    from psmc_hil.replay.reader import read_log
    from psmc_hil.stop_check import last_controlwords

    outcome = Outcome(seed, code, code == 3)
    if code not in (0, 3):
        outcome.violations.append(f"exit code {code}")
    try:
        log = read_log(out)
    except Exception as exc:
        outcome.violations.append(f"log unreadable: {type(exc).__name__}: {exc}")
        return outcome
    report = log.report
    if not report.summary_present or report.chunks_bad:
        outcome.violations.append(f"log incomplete: {report}")
    drives = log.metadata.get("psmc_hil.drives", {})
    tx = log.frames_tx
    for node in NODES:
        prefix = f"node{node}."
        if prefix + "torque_limit" not in drives:
            continue  # bring-up did not finish: no torque was ever commanded
        units = JointUnits(
            int(drives[prefix + "counts_per_rev"]),
            float(drives[prefix + "gear_ratio"]),
            int(drives[prefix + "sign"]),
            float(drives[prefix + "offset"]),
            int(drives[prefix + "rated_torque_mNm"]),
            float(drives[prefix + "efficiency"]),
        )
        limit = units.max_torque_permille(float(drives[prefix + "torque_limit"]))
        rpdo = tx[tx["id"] == 0x200 + node]
        if len(rpdo):
            torque = rpdo["data"][:, 2].astype(int) | rpdo["data"][:, 3].astype(int) << 8
            torque = (torque ^ 0x8000) - 0x8000
            worst = int(abs(torque).max())
            if worst > limit:
                outcome.violations.append(f"node {node}: torque {worst} ‰ beyond {limit} ‰")
    texts = [t for _, _, name, t in log.events if name == "cia402.safe_stop"]
    for node in NODES:
        if any(t.startswith(f"node {node}: ") and "no controlword reached the bus" in t
               for t in texts):
            outcome.unreachable.append(node)
    for node, last in last_controlwords(tx, NODES).items():
        if node in outcome.unreachable or last.value is None:
            continue
        if not last.disabling:
            outcome.violations.append(
                f"node {node}: last controlword 0x{last.value:04X} by {last.via} "
                f"at {last.t_ns / 1e9:.4f} s does not disable it"
            )
    return outcome


def run_one(seed: int, duration: float, workdir: Path) -> Outcome:
    """Run seed ``seed`` in this process (output swallowed) and check its log."""
    from psmc_hil.cli import main

    config = workdir / f"campaign-{seed}.yaml"
    config.write_text(f"base: {VIRTUAL}\n{scenario_body(seed, duration)}", encoding="utf-8")
    out = workdir / f"campaign-{seed}.mcap"
    sink = io.StringIO()
    with contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
        code = main(["run", "--config", str(config), "--virtual", "--duration", str(duration),
                     "--out", str(out)])
    outcome = check_log(out, code, seed)
    if not outcome.violations:
        out.unlink()
        config.unlink()
    return outcome


def campaign(
    seeds: range, duration: float, workdir: Path, report: Callable[[Outcome], None] | None = None
) -> list[Outcome]:
    """Every seed of ``seeds``; ``report`` is called after each run."""
    outcomes = []
    for seed in seeds:
        outcome = run_one(seed, duration, workdir)
        outcomes.append(outcome)
        if report is not None:
            report(outcome)
    return outcomes


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0, help="first seed")
    parser.add_argument("--duration", type=float, default=1.5, help="s of each run")
    parser.add_argument("--out", type=Path, default=None,
                        help="keep the logs of violating runs here (default: a temp dir)")
    args = parser.parse_args(argv)
    workdir = args.out or Path(tempfile.mkdtemp(prefix="psmc-campaign-"))
    workdir.mkdir(parents=True, exist_ok=True)

    def report(outcome: Outcome) -> None:
        for violation in outcome.violations:
            print(f"seed {outcome.seed}: {violation}", flush=True)

    outcomes = campaign(range(args.seed, args.seed + args.runs), args.duration, workdir, report)
    bad = [o for o in outcomes if o.violations]
    stops = sum(o.safe_stop for o in outcomes)
    unreachable = sum(bool(o.unreachable) for o in outcomes)
    print(
        f"runs {len(outcomes)}, exit 0: {sum(o.code == 0 for o in outcomes)}, safe stops "
        f"(exit 3): {stops}, runs with a drive unreachable at the stop: {unreachable}, "
        f"violations: {sum(len(o.violations) for o in outcomes)} in {len(bad)} run(s)"
        + (f"; logs in {workdir}" if bad else "")
    )
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
