"""``python -m virtual_bus``: run the cross-process broker, or simulated drives against one.

- ``serve --socket PATH [--bitrate N] [--timing exact|worst] [--faults FILE] [--seed N]``
- ``drives ...`` (arguments defined by :mod:`virtual_bus.rig_cli`, imported only when used)

Exit codes: 0 done (SIGINT/SIGTERM is a clean stop), 2 usage or setup error, one line on stderr.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import signal
import sys
import threading
from collections.abc import Sequence
from types import FrameType

import yaml

from virtual_bus.broker import Broker
from virtual_bus.errors import SpecError, VirtualBusError
from virtual_bus.faults import FaultSpec, faults_from_sequence
from virtual_bus.medium import Medium

LOG = logging.getLogger("virtual_bus")


def load_fault_file(path: str) -> tuple[FaultSpec, ...]:
    """Bus faults from YAML: a list, ``{bus_faults: [...]}`` or ``{rig: {bus_faults: [...]}}``.

    :raises SpecError: unreadable file or invalid entries (path names the file and key).
    """
    try:
        with open(path, encoding="utf-8") as f:
            doc = yaml.safe_load(f)
    except (OSError, yaml.YAMLError) as exc:
        raise SpecError(path, f"cannot read fault file: {exc}") from exc
    if isinstance(doc, dict) and isinstance(doc.get("rig"), dict):
        return faults_from_sequence(doc["rig"].get("bus_faults"), f"{path}: rig.bus_faults")
    if isinstance(doc, dict):
        unknown = set(doc) - {"bus_faults"}
        if unknown:
            raise SpecError(f"{path}: {sorted(unknown)[0]}", "unknown key (expected bus_faults)")
        return faults_from_sequence(doc.get("bus_faults"), f"{path}: bus_faults")
    return faults_from_sequence(doc, f"{path}: faults")


def _serve(args: argparse.Namespace) -> int:
    faults = load_fault_file(args.faults) if args.faults else ()
    medium = Medium(bitrate=args.bitrate, timing=args.timing, clock="wall", faults=faults,
                    seed=args.seed, name=args.socket)
    try:
        broker = Broker(args.socket, medium)
    except VirtualBusError:
        medium.close()
        raise
    stop = threading.Event()

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        LOG.info("signal %d: shutting down", signum)
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    broker.start()
    LOG.info("virtual_bus broker on %s (%d bit/s, %s timing, %d faults)", args.socket,
             args.bitrate, args.timing, len(faults))
    try:
        while not stop.wait(0.2):
            if not broker.serving:
                print("python -m virtual_bus serve: the broker failed (see the log)",
                      file=sys.stderr)
                return 1
    finally:
        broker.close()
        medium.close()
    return 0


def _positive_int(text: str) -> int:
    value = int(text)
    if value <= 0:
        raise argparse.ArgumentTypeError("must be > 0")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser (``drives`` options are added only when that command runs)."""
    parser = argparse.ArgumentParser(prog="python -m virtual_bus",
                                     description="Virtual CAN bus broker and simulated drives.")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True)
    serve = sub.add_parser("serve", help="run a virtual CAN bus broker on a Unix socket")
    serve.add_argument("--socket", required=True, help="socket path to create (mode 0600)")
    serve.add_argument("--bitrate", type=_positive_int, default=1_000_000, help="bit/s")
    serve.add_argument("--timing", choices=("exact", "worst"), default="exact",
                       help="frame length: stuffing from the bits, or worst case 55+10n")
    serve.add_argument("--faults", help="YAML file with bus faults (the rig.bus_faults spec)")
    serve.add_argument("--seed", type=int, default=0, help="fault random seed")
    sub.add_parser("drives", add_help=False,
                   help="run simulated drives and the plant against a broker (see drives -h)")
    return parser


def _drives(argv: Sequence[str], verbose: bool) -> int:
    try:
        rig_cli = importlib.import_module("virtual_bus.rig_cli")
    except ImportError as exc:
        print(f"python -m virtual_bus drives: not available ({exc})", file=sys.stderr)
        return 2
    parser = argparse.ArgumentParser(prog="python -m virtual_bus drives")
    rig_cli.add_arguments(parser)
    args = parser.parse_args(argv)
    args.verbose = verbose
    return int(rig_cli.run(args))


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    verbose = bool(argv) and argv[0] in ("-v", "--verbose")
    rest = argv[1:] if verbose else argv
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if rest and rest[0] == "drives":
        return _drives(rest[1:], verbose)
    args = build_parser().parse_args(argv)
    try:
        return _serve(args)
    except VirtualBusError as exc:
        print(f"python -m virtual_bus serve: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
