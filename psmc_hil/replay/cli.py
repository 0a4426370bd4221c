"""``psmc-hil replay``: post-analysis of MCAP logs (argument parsing and exit codes only).

::

    psmc-hil replay FILE.mcap [--json] [--plot FIG.png] [--dpi N] [--verify]
                              [--export FMT OUT|-] [--force]
    psmc-hil replay [FILE.mcap] --compare A.mcap B.mcap ... [--json] [--plot FIG.png]
    psmc-hil replay --repair FILE.mcap OUT.mcap [--force]

Exit codes: 0 done; 1 ``--verify`` found a deviation above ``--verify-tolerance``;
2 a usage error or a log/config/output that cannot be used, or a log with lost data
(one line on stderr, ``psmc-hil replay: error: ...``, never a traceback).

Output: the summary table and the ``--verify`` lines (or one JSON document with
``--json``, the verify result included) on stdout; the reader's recovery line of
a truncated or damaged log, progress and the names of written files on stderr,
so ``--json`` output stays machine-readable. ``--export`` prints no table (only
``--json`` or ``--verify`` output, if asked for); ``--export FMT -`` writes the
frames to stdout. ``--export``, ``--repair`` and ``--plot`` never write over an
input; ``--export`` and ``--repair`` refuse an existing file unless ``--force``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from psmc_hil.errors import HilError
from psmc_hil.exit_codes import EXIT_OK, EXIT_USAGE
from psmc_hil.output_file import output_problem
from psmc_hil.replay.analysis import AnalysisOptions, summarize
from psmc_hil.replay.export import TEXT_FORMATS, WRITERS, KeepOpen, export_frames
from psmc_hil.replay.outputs import PLOT_SUFFIXES
from psmc_hil.replay.state_table import STATE_FORMATS
from psmc_hil.replay.table import LabelledSummary, render_table, to_json
from psmc_hil.replay.verify import DEFAULT_TOLERANCE, verify

PROG = "psmc-hil replay"
#: ``--verify`` found a deviation (the other codes: :mod:`psmc_hil.exit_codes`).
EXIT_DEVIATION = 1


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the replay arguments to ``parser`` (the ``replay`` subcommand's parser)."""
    parser.add_argument("file", nargs="?", type=Path, help="the MCAP log")
    parser.add_argument(
        "--compare",
        nargs="+",
        type=Path,
        metavar="LOG",
        default=[],
        help="more logs: the table side by side and the plot with one column per log",
    )
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument(
        "--plot",
        type=Path,
        metavar="FIG",
        help=f"write the Fig. 7-style plot; the suffix is the format ({', '.join(PLOT_SUFFIXES)})",
    )
    parser.add_argument(
        "--dpi", type=int, default=150, metavar="N", help="resolution of --plot (default 150)"
    )
    parser.add_argument(
        "--verify", action="store_true", help="re-run the control law and compare its outputs"
    )
    parser.add_argument(
        "--verify-tolerance",
        type=float,
        default=DEFAULT_TOLERANCE,
        metavar="ABS",
        help=f"largest acceptable deviation for --verify (default {DEFAULT_TOLERANCE:g})",
    )
    parser.add_argument(
        "--export",
        nargs=2,
        metavar=("FMT", "OUT"),
        help=f"write the raw frames with python-can: FMT one of {', '.join(WRITERS)}; "
        "OUT '-' is stdout (text formats); "
        f"or the state table (one row per cycle): {' or '.join(STATE_FORMATS)}",
    )
    parser.add_argument(
        "--repair",
        nargs=2,
        type=Path,
        metavar=("FILE", "OUT"),
        help="write a complete, indexed copy of a torn or damaged log (a kill -9'd run)",
    )
    parser.add_argument(
        "--force", action="store_true", help="let --export / --repair replace an existing OUT"
    )
    defaults = AnalysisOptions()
    parser.add_argument(
        "--tolerance",
        type=float,
        default=defaults.tolerance,
        metavar="M",
        help=f"recovery tolerance on |p - p_d| in m (default {defaults.tolerance:g})",
    )
    parser.add_argument(
        "--rest-window",
        type=float,
        default=defaults.rest_window,
        metavar="S",
        help=f"rest error over the last S seconds (default {defaults.rest_window:g})",
    )
    parser.add_argument(
        "--bus-window",
        type=float,
        default=defaults.bus_window,
        metavar="S",
        help=f"window of the peak bus load in s (default {defaults.bus_window:g})",
    )


def run(args: argparse.Namespace) -> int:
    """Carry out ``psmc-hil replay`` on parsed arguments; returns the exit code."""
    try:
        return _run(args)
    except (HilError, OSError) as exc:
        return _fail(str(exc) or type(exc).__name__)


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry (``python -m psmc_hil.replay.cli``)."""
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


def _run(args: argparse.Namespace) -> int:
    paths = ([args.file] if args.file is not None else []) + list(args.compare)
    if args.repair is not None:
        return _repair(args, paths)
    problem = _usage_problem(args, paths)
    if problem is not None:
        return _fail(problem)
    options = AnalysisOptions(
        tolerance=args.tolerance, rest_window=args.rest_window, bus_window=args.bus_window
    )
    logs = [_read(path) for path in paths]
    items = [
        LabelledSummary.of(label, log, summarize(log, options))
        for label, log in zip(_labels(paths), logs, strict=True)
    ]
    if args.verify:
        verified = _verify_logs(items, logs, args)
        if verified is None:
            return EXIT_USAGE
        items = verified
    # with --export FMT -, stdout carries the frames only
    lines = sys.stderr if args.export is not None and args.export[1] == "-" else sys.stdout
    if args.json:
        sys.stdout.write(to_json(items) + "\n")
    else:
        if args.export is None:
            sys.stdout.write(render_table(items))
        for item in items:
            if item.verify is not None:
                prefix = f"{item.label}: " if len(items) > 1 else ""
                lines.write(prefix + item.verify.describe() + "\n")
    sys.stdout.flush()
    failed = any(item.verify is not None and not item.verify.ok for item in items)
    code = EXIT_DEVIATION if failed else EXIT_OK
    if args.plot is not None:
        from psmc_hil.replay.plot import write_plot

        write_plot(
            [(i.label, log, i.summary) for i, log in zip(items, logs, strict=True)],
            args.plot,
            dpi=args.dpi,
        )
        print(f"plot written to {args.plot}", file=sys.stderr)
    if args.export is not None:
        fmt, out = args.export
        if fmt.lower() in STATE_FORMATS:
            from psmc_hil.replay.state_table import export_states

            rows = export_states(logs[0], fmt.lower(), out)
            print(f"{rows} cycle states written to {out} ({fmt.lower()})", file=sys.stderr)
        else:
            target: Any = KeepOpen(sys.stdout) if out == "-" else out
            try:
                count = export_frames(logs[0], fmt, target)
            except BrokenPipeError:
                if out != "-":
                    raise
                # the reader of the pipe stopped (``| head``): its choice, not an error
                os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
                return code
            where = "stdout" if out == "-" else out
            print(f"{count} frames written to {where} ({fmt.lower().lstrip('.')})", file=sys.stderr)
    damaged = [log for log in logs if log.report.damaged]
    if damaged:
        # The summary of what was recovered is out; the damage still makes the run fail.
        return _fail(f"{damaged[0].path}: damaged log: {damaged[0].report.describe()}")
    return code


def _repair(args: argparse.Namespace, paths: list[Path]) -> int:
    """``--repair FILE OUT``: write the indexed copy, say what it holds and what was lost."""
    if paths or args.export or args.plot or args.verify or args.json:
        return _fail("--repair FILE OUT takes no other log, --export, --plot, --verify or --json")
    source, out = args.repair
    problem = output_problem(
        out, [source], force=args.force, option="--repair", suffixes=(".mcap",)
    )
    if problem is not None:
        return _fail(problem)
    from psmc_hil.replay.repair import repair

    result = repair(source, out)
    print(f"{out}: {result.describe()}", file=sys.stderr)
    return EXIT_OK


def _usage_problem(args: argparse.Namespace, paths: list[Path]) -> str | None:
    """What is wrong with the arguments, before any file is read (None: nothing)."""
    if not paths:
        return "give a log file (FILE.mcap) or --compare A.mcap B.mcap ..."
    if args.export is not None:
        if len(paths) > 1:
            return "--export takes one log, not --compare"
        fmt, out = args.export
        name = fmt.lower().lstrip(".")
        if name not in WRITERS and fmt.lower() not in STATE_FORMATS:
            known = ", ".join([*WRITERS, *STATE_FORMATS])
            return f"unknown export format {fmt!r}; use one of {known}"
        if out == "-":
            if name not in TEXT_FORMATS:
                return f"--export {name} - : {name} is binary; give a file name"
            if args.json:
                return "--export FMT - writes the frames to stdout; --json cannot go there too"
        else:
            problem = output_problem(Path(out), paths, force=args.force, option="--export")
            if problem is not None:
                return problem
    if args.plot is not None:
        problem = output_problem(
            args.plot, paths, force=True, option="--plot", suffixes=PLOT_SUFFIXES
        )
        if problem is not None:
            return problem
    if not 10 <= args.dpi <= 1200:
        return f"--dpi must be between 10 and 1200, got {args.dpi}"
    for name, value in (
        ("--tolerance", args.tolerance),
        ("--rest-window", args.rest_window),
        ("--bus-window", args.bus_window),
    ):
        if not value > 0:
            return f"{name} must be > 0, got {value:g}"
    if not args.verify_tolerance >= 0:
        return f"--verify-tolerance must be >= 0, got {args.verify_tolerance:g}"
    return None


def _verify_logs(
    items: list[LabelledSummary], logs: list[Any], args: argparse.Namespace
) -> list[LabelledSummary] | None:
    """``--verify`` on every log: the items with their results, or None (after the error
    line) when a log cannot be verified."""
    tty = sys.stderr.isatty()
    verified = []
    for item, log in zip(items, logs, strict=True):
        try:
            result = verify(
                log,
                tolerance=args.verify_tolerance,
                progress=_progress(f"verifying {item.label}") if tty else None,
            )
        except HilError as exc:
            _fail(f"{item.label}: cannot verify: {exc}")
            return None
        finally:
            if tty:
                sys.stderr.write("\r\033[K")
        verified.append(dataclasses.replace(item, verify=result))
    return verified


def _labels(paths: list[Path]) -> list[str]:
    """Column headings: the file names, or the paths as given when names repeat."""
    names = [path.name for path in paths]
    return names if len(set(names)) == len(names) else [str(path) for path in paths]


def _read(path: Path) -> Any:
    """Read one log; the reader's line goes to stderr when the log is incomplete.

    :raises LogReadError: not readable at all, or damaged (bad chunks or messages: the
        summary of the rest is printed first), or without any gateway data.
    """
    from psmc_hil.replay.reader import LogReadError, read_log

    tty = sys.stderr.isatty()
    log = read_log(path, progress=_progress(f"reading {path.name}") if tty else None)
    if tty:
        sys.stderr.write("\r\033[K")
    report = log.report
    if not report.complete or report.unknown:
        print(f"{path.name}: {report.describe()}", file=sys.stderr)
    if len(log.states) == 0 and len(log.frames_rx) == 0 and len(log.frames_tx) == 0:
        unknown = ", ".join(sorted(set(report.unknown.values())))
        what = f" (unknown schemas: {unknown})" if unknown else ""
        raise LogReadError(f"{path}: no psmc-hil states or CAN frames in the log{what}")
    return log


def _progress(what: str) -> Callable[[int, int], None]:
    """A progress line on stderr (a terminal), rewritten in place."""

    def show(done: int, total: int) -> None:
        share = 100.0 * done / total if total else 100.0
        sys.stderr.write(f"\r{what}: {share:5.1f} %")
        sys.stderr.flush()

    return show


def _fail(message: str) -> int:
    print(f"{PROG}: error: {message}", file=sys.stderr)
    return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
