"""Reproduce the paper's Fig. 7 on the virtual rig: settings A–D of Table I, side by side.

Runs ``configs/paper/{A,B,C,D}.yaml`` (the paper's experiment: figure-eight, torque cut
1.8–4.2 s, F = 40 N with the joints' torque limits) in lockstep, then writes

- ``docs/fig7.png``: one column per setting, shared axes (desired and actual y, ‖p − p_d‖,
  torques and their limits, κ);
- ``docs/fig7-table.txt``: ``psmc-hil replay --compare`` of the four logs;
- ``docs/fig7-claims.txt``: the figures behind each of the paper's claims (see docs/fig7.md),
  including the force noise in normal operation, which the replay table does not show.

The MCAP logs go to a temporary folder (``--keep DIR`` keeps them).

Usage: ``python tools/fig7.py [--keep DIR]``
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
import tempfile
from pathlib import Path

import numpy as np

from psmc_hil.config import load_config
from psmc_hil.gateway import run_gateway
from psmc_hil.log.schemas import CycleFlag
from psmc_hil.options import RunOptions
from psmc_hil.replay.analysis import summarize
from psmc_hil.replay.plot import write_plot
from psmc_hil.replay.reader import LogData, read_log
from psmc_hil.replay.table import LabelledSummary, render_table

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
SETTINGS = ("A", "B", "C", "D")
#: Normal operation for the noise figure: moving, before the cut (s, experiment time).
NORMAL = (0.2, 1.7)
#: The rest window of the paper ("after t = 7 sec").
REST = 7.0


def run_setting(name: str, out: Path) -> None:
    """Run one setting of Table I on the virtual rig into ``out``."""
    config = load_config(ROOT / "configs" / "paper" / f"{name}.yaml", virtual=True)
    with contextlib.redirect_stdout(io.StringIO()):
        code = run_gateway(config, RunOptions(virtual=True, out=out, force=True))  # --keep again
    if code != 0:
        raise SystemExit(f"setting {name}: the run ended with exit code {code}")


def claims(name: str, log: LogData) -> str:
    """The numbers behind the paper's claims for one setting."""
    s = log.states
    t = s["t"]
    err = np.linalg.norm(s["p"] - s["p_d"], axis=1)
    normal = (t >= NORMAL[0]) & (t < NORMAL[1])
    # Force noise: RMS of the cycle-to-cycle change of f in normal operation. The trajectory
    # changes f smoothly (µN per cycle); what is left is the velocity noise of the encoder
    # quantisation times the gains (the paper's "magnified noise in the velocity signal").
    df = np.diff(s["f"][normal], axis=0)
    noise = float(np.sqrt(np.mean(np.sum(df * df, axis=1))))
    after = (t >= 4.2) & (t < REST)
    y_err = s["p"][:, 1] - s["p_d"][:, 1]
    rest = t >= REST
    speed = np.linalg.norm(s["v"][after], axis=1)
    saturated = float(np.mean((s["flags"][normal] & CycleFlag.SATURATED) != 0))
    return (
        f"{name}: tracking RMS {np.sqrt(np.mean(err[normal] ** 2)) * 1e3:.3f} mm, "
        f"max {err[normal].max() * 1e3:.3f} mm; force noise {noise:.3f} N/cycle; "
        f"saturated {saturated * 100:.0f} % of normal cycles; after 4.2 s: max |y error| "
        f"{np.abs(y_err[after]).max() * 1e3:.1f} mm, y error sign changes "
        f"{int(np.sum(np.diff(np.sign(y_err[after])) != 0))}, peak speed {speed.max():.3f} m/s; "
        f"rest (t >= {REST:g} s) mean error {err[rest].mean() * 1e3:.3f} mm"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--keep", type=Path, help="keep the MCAP logs in this folder")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        runs, items, lines = [], [], []
        for name in SETTINGS:
            out = folder / f"{name}.mcap"
            print(f"setting {name} ...", file=sys.stderr)
            run_setting(name, out)
            log = read_log(out)
            summary = summarize(log)
            runs.append((name, log, summary))
            items.append(LabelledSummary.of(name, log, summary))
            lines.append(claims(name, log))
        write_plot(runs, DOCS / "fig7.png", dpi=100, named=True)
        (DOCS / "fig7-table.txt").write_text(render_table(items) + "\n", encoding="utf-8")
        (DOCS / "fig7-claims.txt").write_text("\n".join(lines) + "\n", encoding="utf-8")
    print("\n".join(lines))
    print(f"wrote {DOCS / 'fig7.png'}, {DOCS / 'fig7-table.txt'}, {DOCS / 'fig7-claims.txt'}")


if __name__ == "__main__":
    main()
