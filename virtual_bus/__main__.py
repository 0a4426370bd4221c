"""``python -m virtual_bus``: run the cross-process broker, or simulated drives against one.

- ``serve --socket PATH [--bitrate N] [--frame-timing exact|worst] [--faults FILE] [--seed N]
  [--drives FILE [--start X Y]] [--priority N] [--mlockall] [--cpu N] [--spin S]
  [--behind-log FILE]``
- ``drives ...`` (arguments defined by :mod:`virtual_bus.rig_cli`, imported only when used)

``serve --drives FILE`` hosts the simulated drives and the plant of a gateway YAML file inside
the broker's process, on the broker's medium (:func:`virtual_bus.rig_cli.host_on_medium`):
they are powered up before the socket accepts anyone, so a client finds them in NMT
pre-operational (their boot-up went out before it connected; an NMT reset brings a new one).
The medium then carries the file's ``rig.bus_faults`` (unless ``--faults`` is given) with its
``scenario.seed`` (unless ``--seed`` is). ``--priority N`` runs the broker under SCHED_FIFO at
N, ``--mlockall`` locks its memory (no page faults while it serves), ``--cpu N`` pins it to one
CPU; each, when refused, is one warning line and the broker runs without it.
``--behind-log FILE`` writes a line for each time the broker handled a bus event a millisecond
or more late (:mod:`virtual_bus.behind`: the simulated bus stood still; the machine did not
run the broker).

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
from typing import Any

import yaml

from psmc_hil.rtos import apply_realtime
from virtual_bus.behind import BEHIND_NS, BehindLog
from virtual_bus.broker import Broker
from virtual_bus.errors import SpecError, VirtualBusError, VirtualBusInitializationError
from virtual_bus.faults import FaultSpec, faults_from_sequence
from virtual_bus.medium import Medium
from virtual_bus.serving import without_collector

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


def _realtime_settings(priority: int | None, mlockall: bool, cpu: int | None) -> None:
    """SCHED_FIFO and CPU affinity of this process (the broker's thread inherits them, it is
    started afterwards); each refused setting is one warning, and serving goes on without it."""
    for ok, message in apply_realtime(priority, mlockall, cpu):
        LOG.log(logging.INFO if ok else logging.WARNING, "%s", message)


def _serve(args: argparse.Namespace) -> int:
    hosted: Any = None
    spec: Any = None
    rig_file: Any = None
    file_seed = 0
    if args.drives:
        hosted = importlib.import_module("virtual_bus.rig_cli")
        try:
            rig_file = hosted.load_rig_file(args.drives)
            spec, file_seed = rig_file.spec, rig_file.seed
        except SpecError as exc:
            where = f"{args.drives}: {exc.path}" if exc.path else args.drives
            raise SpecError(where, exc.problem) from None
    if args.faults:
        faults = load_fault_file(args.faults)
    else:
        faults = tuple(spec.bus_faults) if spec is not None else ()
    seed = args.seed if args.seed is not None else file_seed
    medium = Medium(bitrate=args.bitrate, frame_timing=args.frame_timing, clock="wall",
                    faults=faults, seed=seed, name=args.socket)
    rig = None
    broker = None
    try:
        behind = BehindLog(args.behind_log)
    except OSError as exc:
        medium.close()
        raise VirtualBusInitializationError(
            f"--behind-log {args.behind_log}: {exc.strerror or exc}") from None
    try:
        broker = Broker(args.socket, medium, spin_ns=round(args.spin * 1e9), behind=behind)
        if hosted is not None:
            start = (args.start[0], args.start[1]) if args.start else None
            try:
                rig = hosted.host_on_medium(
                    medium, spec, start=start, first_sync_at=rig_file.t0,
                    sync_period=rig_file.period,
                    expect=broker.poll_window if args.spin > 0 else None)
            except SpecError as exc:
                raise SpecError(f"{args.drives}: {exc.path}", exc.problem) from None
    except VirtualBusError:
        if broker is not None:
            broker.close()
        medium.close()
        behind.close()
        raise
    stop = threading.Event()

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        LOG.info("signal %d: shutting down", signum)
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    _realtime_settings(args.priority, args.mlockall, args.cpu)
    try:
        with without_collector():
            return _serve_until_signal(broker, medium, rig, stop, args, len(faults))
    finally:
        behind.close()
        if behind.count:
            LOG.info("the broker fell behind its bus %d time(s) by %.1f ms or more "
                     "(longest %.1f ms)", behind.count, BEHIND_NS / 1e6, behind.longest_ns / 1e6)


def _serve_until_signal(broker: Broker, medium: Medium, rig: Any, stop: threading.Event,
                        args: argparse.Namespace, fault_count: int) -> int:
    """Serve until ``stop`` is set or the broker fails; then close broker, rig and medium."""
    broker.start()
    LOG.info("virtual_bus broker on %s (%d bit/s, %s timing, %d faults)", args.socket,
             args.bitrate, args.frame_timing, fault_count)
    if rig is not None:
        LOG.info("simulated drives (nodes %s) of %s on the broker's bus",
                 ", ".join(str(d.node_id) for d in rig.drives), args.drives)
    try:
        while not stop.wait(0.2):
            if not broker.serving:
                print("python -m virtual_bus serve: the broker failed (see the log)",
                      file=sys.stderr)
                return 1
    finally:
        broker.close()
        if rig is not None:
            rig.close()
        medium.close()
    return 0


def _positive_int(text: str) -> int:
    value = int(text)
    if value <= 0:
        raise argparse.ArgumentTypeError("must be > 0")
    return value


def _fifo_priority(text: str) -> int:
    value = int(text)
    if not 1 <= value <= 99:
        raise argparse.ArgumentTypeError("must be 1..99")
    return value


def _nonnegative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError("must be >= 0")
    return value


def _spin_seconds(text: str) -> float:
    value = float(text)
    if not 0.0 <= value <= 0.001:
        raise argparse.ArgumentTypeError("must be 0..0.001 s")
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
    serve.add_argument("--frame-timing", choices=("exact", "worst"), default="exact",
                       help="frame length: stuffing from the bits, or worst case 55+10n")
    serve.add_argument("--faults", help="YAML file with bus faults (the rig.bus_faults spec)")
    serve.add_argument("--seed", type=int, default=None,
                       help="fault random seed (default: the --drives file's scenario.seed, 0)")
    serve.add_argument("--drives", metavar="FILE",
                       help="gateway YAML file: host its simulated drives and plant in this "
                            "process, on the broker's bus")
    serve.add_argument("--start", nargs=2, type=float, metavar=("X", "Y"),
                       help="with --drives: start point of the tool in m, when the file has "
                            "no rig.start")
    serve.add_argument("--priority", type=_fifo_priority, default=None,
                       help="SCHED_FIFO priority 1..99 of the broker (default: normal)")
    serve.add_argument("--mlockall", action="store_true",
                       help="lock the broker's memory (mlockall; default: pageable)")
    serve.add_argument("--cpu", type=_nonnegative_int, default=None,
                       help="pin the broker to this CPU (default: any)")
    serve.add_argument("--spin", type=_spin_seconds, default=0.0, metavar="S",
                       help="poll instead of sleeping for the last S s before each bus event "
                            "(0..0.001; default 0: sleep)")
    serve.add_argument("--behind-log", metavar="FILE", default=None,
                       help="write a line 'START_NS LENGTH_NS' (CLOCK_MONOTONIC) for each time a "
                            "bus event was handled 1 ms or more late (default: not watched)")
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
