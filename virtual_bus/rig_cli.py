"""``python -m virtual_bus drives --config FILE --socket PATH``: the virtual rig in real time.

Loads the gateway's YAML file, builds the rig it describes (:mod:`virtual_bus.spec`), connects
to a broker (``python -m virtual_bus serve --socket PATH``) and runs the simulated drives and
the plant on the wall clock until SIGINT or SIGTERM (exit 0). A bad file or an unreachable
broker is one line on stderr and exit 2.

The start pose is ``rig.start`` of the file, else ``--start X Y``, else the centre of the
paper's figure-eight. The first SYNC the drives receive is at the file's ``scenario.t0``
(experiment time of the gateway's first cycle, default 0): fault, wall and force windows
count from the experiment's time 0, as in the lockstep rig.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
import threading
from pathlib import Path
from types import FrameType
from typing import Any

import can
import yaml

from virtual_bus.errors import SpecError, VirtualBusError
from virtual_bus.rig import Rig
from virtual_bus.spec import RigSpec

LOG = logging.getLogger(__name__)
_PROG = "python -m virtual_bus drives"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``drives`` command's options to ``parser``."""
    parser.add_argument("--config", required=True, help="gateway YAML file describing the rig")
    parser.add_argument("--socket", required=True, help="Unix socket of the broker")
    parser.add_argument(
        "--start",
        nargs=2,
        type=float,
        metavar=("X", "Y"),
        help="start point of the tool in m, when the file has no rig.start",
    )


def load_spec(path: str) -> tuple[RigSpec, float]:
    """The rig of a YAML file, and the experiment time of the first cycle (``scenario.t0``).

    :raises SpecError: unreadable file, not a mapping, or an invalid rig (``.path`` is the
        key path; the file is named in the message by :func:`run`).
    """
    try:
        with open(path, encoding="utf-8") as f:
            document: Any = yaml.safe_load(f)
    except OSError as exc:
        raise SpecError("", f"cannot read: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise SpecError("", f"not valid YAML: {exc}".replace("\n", " ")) from None
    if not isinstance(document, dict):
        raise SpecError("", "must be a YAML mapping")
    scenario = document.get("scenario") or {}
    t0 = scenario.get("t0", 0.0) if isinstance(scenario, dict) else 0.0
    if isinstance(t0, bool) or not isinstance(t0, int | float) or not math.isfinite(t0):
        raise SpecError("scenario.t0", f"must be a number of seconds, got {t0!r}")
    return RigSpec.from_config_mapping(document, base_dir=Path(path).parent), float(t0)


def run(args: argparse.Namespace) -> int:
    """Run the rig until SIGINT/SIGTERM.

    :return: 0 after a signal, 2 on a bad configuration or broker, 1 when the bus is lost
        (one line on stderr).
    """
    try:
        spec, t0 = load_spec(args.config)
    except SpecError as exc:
        where = f"{args.config}: {exc.path}" if exc.path else args.config
        print(f"{_PROG}: {where}: {exc.problem}", file=sys.stderr)
        return 2
    stop = threading.Event()
    # The drives answer SYNC on the port's threads: a waking thread must not wait the
    # interpreter's default 5 ms for the GIL.
    sys.setswitchinterval(2e-4)

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        LOG.info("signal %d: stopping the drives", signum)
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        bus = can.Bus(interface="virtual_bus", channel=args.socket)
    except (can.CanError, OSError) as exc:
        print(f"{_PROG}: cannot reach the broker at {args.socket}: {exc}", file=sys.stderr)
        return 2
    try:
        start = (args.start[0], args.start[1]) if args.start else None
        rig = Rig.attach_bus(bus, spec, start=start, first_sync_at=t0)
    except (SpecError, VirtualBusError) as exc:
        bus.shutdown()
        print(f"{_PROG}: {args.config}: {exc}", file=sys.stderr)
        return 2
    nodes = ", ".join(str(d.node_id) for d in rig.drives)
    LOG.info("simulated drives (nodes %s) on %s", nodes, args.socket)
    try:
        while not stop.wait(0.2):
            if not rig.connected:
                print(f"{_PROG}: lost the bus at {args.socket}", file=sys.stderr)
                return 1
    finally:
        rig.close()
        bus.shutdown()
    return 0
