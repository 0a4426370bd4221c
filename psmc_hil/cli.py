"""The ``psmc-hil`` command line: argument parsing and exit codes only.

::

    psmc-hil --virtual [RUN OPTIONS]     the default virtual rig (configs/virtual.yaml), lockstep
    psmc-hil run --config FILE [--virtual] [RUN OPTIONS]
    psmc-hil replay FILE.mcap [...]      post-analysis of a log (psmc_hil.replay.cli)
    psmc-hil check-config FILE           validate a configuration
    psmc-hil sweep --config FILE --grid KEY=V1,V2,... --out DIR [...]   (psmc_hil.sweep)
    psmc-hil --version

RUN OPTIONS (one definition, :func:`add_run_arguments`, for ``run`` and ``--virtual``):
``--config FILE --realtime --duration S --out FILE.mcap --force --seed N --set KEY=VALUE``;
everywhere
``-q``/``-v`` (the level of the ``psmc_hil`` logger, :mod:`psmc_hil.cli_logging`).

Exit codes:

- 0: done (also after SIGINT/SIGTERM, which the gateway turns into an orderly shutdown);
- 2: usage or configuration error: bad arguments, a configuration that fails to validate,
  a configuration the drives layer rejects (``drivers.errors.DriveConfigError``, e.g. a bus
  load above the ceiling), an input or output file or the CAN interface that cannot be
  opened (``OSError``, ``BusOpenError``), a log file refused (:mod:`psmc_hil.log_target`);
  any error of ``psmc-hil replay``;
- 3: safe stop: the gateway's own safe stop, or any other error of the package's kinds
  (``HilError``, ``DriveError``, python-can's ``CanError``) escaping the gateway;
- 130: interrupted before the gateway could install its signal handlers.

Every expected failure prints one line to stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

import can

import psmc_hil
from psmc_hil.cli_logging import console_logging
from psmc_hil.config import load_config
from psmc_hil.config_model import Config
from psmc_hil.errors import ConfigError, HilError
from psmc_hil.exit_codes import EXIT_INTERRUPTED, EXIT_OK, EXIT_SAFE_STOP, EXIT_USAGE
from psmc_hil.options import RunOptions
from psmc_hil.overrides import add_override_argument, parse_assignments
from psmc_hil.package_data import configs_dir, find_config
from psmc_hil.plausibility import print_warnings, warnings_suffix
from psmc_hil.sweep import add_sweep_command

_log = logging.getLogger("psmc_hil.cli")

DEFAULT_VIRTUAL_CONFIG = Path("configs") / "virtual.yaml"
"""``psmc-hil --virtual`` runs this file: in the current directory if there is one, else the
shipped one (:func:`psmc_hil.package_data.configs_dir`)."""

EXIT_CODES = """exit codes:
  0    done (also after Ctrl-C / SIGTERM: orderly shutdown)
  1    done, but the log lost messages (real time: the log writer fell behind)
  2    usage or configuration error, a file that cannot be read or written (one line)
  3    safe stop: a watchdog or drive fault stopped the run (one line says which and when)
  130  interrupted before the run started"""

_MAIN_EPILOG = f"""examples:
  psmc-hil --virtual                                  the paper's experiment, lockstep
  psmc-hil --virtual --duration 2 --out x.mcap        2 s, log to x.mcap
  psmc-hil --virtual --config configs/paper/A.yaml    another configuration
  psmc-hil run --config configs/robot-example.yaml    on the robot's CAN bus
  psmc-hil replay x.mcap --plot x.png                 analyse and plot a log
  psmc-hil check-config configs/robot-example.yaml    validate without running

Logs go to ./runs/ of the current directory unless --out (or log.path) says otherwise.
Without ./configs/, configs/... names the configurations shipped with the package.

{EXIT_CODES}"""

_RUN_EPILOG = f"""examples:
  psmc-hil run --config configs/paper/C.yaml --duration 2.5 --seed 7
  psmc-hil run --config configs/robot-example.yaml --virtual --realtime
  psmc-hil run --config configs/virtual.yaml --out x.mcap --force

{EXIT_CODES}"""

_CHECK_EPILOG = """examples:
  psmc-hil check-config configs/virtual.yaml
  psmc-hil check-config my-robot.yaml && psmc-hil run --config my-robot.yaml

exit codes:
  0    the configuration is valid (one line: ok: FILE (...))
  2    it is not (one line: FILE:LINE: key.path: problem)"""

_REPLAY_EPILOG = """examples:
  psmc-hil replay x.mcap                     summary table
  psmc-hil replay x.mcap --json              the same as JSON
  psmc-hil replay x.mcap --plot x.png        Fig. 7-style plot
  psmc-hil replay x.mcap --verify            re-run the control law on the log
  psmc-hil replay --compare A.mcap B.mcap    side by side

exit codes:
  0    done
  1    --verify found a deviation above the tolerance
  2    usage error, or a log or output that cannot be used (one line)"""

#: Destinations of the run options (for "given where they do not belong").
_RUN_DESTS = ("config", "realtime", "duration", "out", "force", "seed", "set", "live", "pace")


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line.

    :param argv: arguments without the program name; default ``sys.argv[1:]``.
    :returns: the exit code (see the module docstring).
    """
    args_list = list(sys.argv[1:] if argv is None else argv)
    if args_list[:1] == ["replay"]:
        return _replay(args_list[1:])
    parser = build_parser()
    try:
        args = parser.parse_args(args_list)
        if args.default_virtual and args.command is not None:
            parser.error("--virtual alone runs the default rig; with a command, use run --virtual")
        given = [d for d in _RUN_DESTS if hasattr(args, d)]
        bare = args.command is None and not args.default_virtual
        stray = args.command == "check-config" or bare
        if given and stray:  # (a command with options of the same names has its own)
            parser.error(f"--{given[0]} is an option of run and of --virtual")
    except SystemExit as exc:  # argparse: --help, --version (0) and usage errors (2)
        return _exit_code(exc)
    verbosity = getattr(args, "verbose", 0), getattr(args, "quiet", 0)
    try:
        with console_logging(*verbosity, terminal=sys.stdout.isatty()):
            return _command(args, parser)
    except ConfigError as exc:
        return _fail(str(exc), EXIT_USAGE)
    except KeyboardInterrupt:
        return _fail("psmc-hil: interrupted", EXIT_INTERRUPTED)


def _command(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    """Dispatch a parsed command line (the console handler installed)."""
    if getattr(args, "handler", None) is not None:  # a command of its own module
        return int(args.handler(args))
    if args.command == "check-config":
        return _check_config(_config_path(args.file))
    if args.command == "run":
        return _run(args, _config_path(args.config), virtual=args.virtual)
    if args.default_virtual:
        config = getattr(args, "config", None)
        path = find_default_virtual_config() if config is None else _config_path(config)
        return _run(args, path, virtual=True)
    parser.print_usage(sys.stderr)
    return _fail("psmc-hil: error: give a command, or --virtual", EXIT_USAGE)


def add_verbosity_arguments(parser: argparse.ArgumentParser) -> None:
    """``-q``/``-v`` (repeatable; counted across the main parser and a command's)."""
    parser.add_argument(
        "-v", "--verbose", action="count", default=argparse.SUPPRESS,
        help="more messages (the psmc_hil logger at DEBUG)",
    )
    parser.add_argument(
        "-q", "--quiet", action="count", default=argparse.SUPPRESS,
        help="fewer messages: -q warnings and errors only, -qq errors only",
    )


def add_run_arguments(parser: argparse.ArgumentParser, *, config_required: bool) -> None:
    """The options of one run, shared by ``run`` and ``--virtual``.

    Defaults are left out of the namespace (``argparse.SUPPRESS``): an option is an attribute
    only if given, so the main parser's and the command's do not overwrite each other.
    """
    parser.add_argument(
        "--config",
        required=config_required,
        default=argparse.SUPPRESS,
        metavar="FILE",
        help="configuration (YAML)"
        + ("" if config_required else f"; default: {DEFAULT_VIRTUAL_CONFIG}"),
    )
    parser.add_argument(
        "--realtime",
        action="store_true",
        default=argparse.SUPPRESS,
        help="virtual rig on the wall clock, drives in their own process (default: lockstep)",
    )
    parser.add_argument(
        "--duration", type=float, default=argparse.SUPPRESS, metavar="S",
        help="override scenario.duration, s",
    )
    parser.add_argument(
        "--out", type=Path, default=argparse.SUPPRESS, metavar="FILE.mcap",
        help="the log file (override log.path); default: ./runs/NAME-TIME.mcap",
    )
    parser.add_argument(
        "--force", action="store_true", default=argparse.SUPPRESS,
        help="write over an existing log file (never over an input of the run)",
    )
    parser.add_argument(
        "--seed", type=int, default=argparse.SUPPRESS, metavar="N", help="override scenario.seed"
    )
    add_override_argument(parser)
    parser.add_argument(
        "--live", default=argparse.SUPPRESS, metavar="[HOST:]PORT",
        help="serve the run to Foxglove over WebSocket (host 127.0.0.1 unless named; port 0: "
        "any free one, printed); needs the live extra",
    )
    parser.add_argument(
        "--pace", type=float, default=argparse.SUPPRESS, metavar="FACTOR",
        help="lockstep: simulated time runs at FACTOR x wall time (default 1 with --live)",
    )


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``psmc-hil`` (``replay`` is listed, and parsed by its own)."""
    raw = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(
        prog="psmc-hil",
        description="PSMC drive gateway over CAN: run, replay, validate configurations.",
        epilog=_MAIN_EPILOG,
        formatter_class=raw,
    )
    parser.add_argument("--version", action="version", version=f"psmc-hil {psmc_hil.__version__}")
    parser.add_argument(
        "--virtual",
        dest="default_virtual",
        action="store_true",
        help=f"run the default virtual rig ({DEFAULT_VIRTUAL_CONFIG}) in lockstep; "
        "takes the run options below",
    )
    add_verbosity_arguments(parser)
    add_run_arguments(parser, config_required=False)
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")

    run = commands.add_parser(
        "run", help="run the gateway on a configuration", epilog=_RUN_EPILOG, formatter_class=raw
    )
    run.add_argument(
        "--virtual",
        action="store_true",
        help="on the virtual rig (simulated drives and plant) instead of the configured bus",
    )
    add_run_arguments(run, config_required=True)
    add_verbosity_arguments(run)

    commands.add_parser(
        "replay", help="analyse an MCAP log (see psmc-hil replay --help)", add_help=False
    )

    check = commands.add_parser(
        "check-config",
        help="validate a configuration and exit",
        epilog=_CHECK_EPILOG,
        formatter_class=raw,
    )
    check.add_argument("file", metavar="FILE", help="configuration (YAML)")
    add_verbosity_arguments(check)
    add_sweep_command(commands)
    return parser


def _config_path(given: str) -> Path:
    """:func:`psmc_hil.package_data.find_config`, saying so when it took a shipped file."""
    path = find_config(Path(given))
    if path != Path(given):
        _log.info("psmc-hil: %s: none in the current directory; the shipped %s", given, path)
    return path


def find_default_virtual_config() -> Path:
    """``configs/virtual.yaml`` in the current directory, else the shipped one.

    :raises ConfigError: neither exists.
    """
    here = DEFAULT_VIRTUAL_CONFIG
    shipped = configs_dir().joinpath(*DEFAULT_VIRTUAL_CONFIG.parts[1:])
    if here.is_file():
        return here
    if shipped.is_file():
        _log.info("psmc-hil: %s: none in the current directory; the shipped %s", here, shipped)
        return shipped
    raise ConfigError(
        f"{here}: not found here nor at {shipped}; use psmc-hil run --config FILE --virtual"
    )


def summary_line(config: Config, shown_as: str) -> str:
    """``ok: FILE (2 joints, five_bar, figure_eight, 9 s, virtual rig)``."""
    where = "virtual rig" if config.is_virtual else f"{config.bus.interface} {config.bus.channel}"
    return (
        f"ok: {shown_as} ({len(config.joints)} joints, {config.robot.kinematics}, "
        f"{config.trajectory.kind}, {config.scenario.duration:g} s, {where})"
    )


def _check_config(path: Path) -> int:
    config = load_config(path)
    print_warnings(config)
    print(summary_line(config, str(path)) + warnings_suffix(config))
    return EXIT_OK


def _run(args: argparse.Namespace, path: Path, *, virtual: bool) -> int:
    duration: float | None = getattr(args, "duration", None)
    seed: int | None = getattr(args, "seed", None)
    out: Path | None = getattr(args, "out", None)
    config = load_config(path, virtual=virtual)
    print_warnings(config)  # with the file's lines (the overrides do not change them)
    settings = parse_assignments(getattr(args, "set", None) or [])
    config = config.with_overrides(duration=duration, seed=seed, log_path=out, settings=settings)
    options = RunOptions(
        virtual=config.is_virtual,
        realtime=bool(getattr(args, "realtime", False)),
        duration=duration,
        out=out,
        seed=seed,
        progress=sys.stdout.isatty(),
        force=bool(getattr(args, "force", False)),
        live=getattr(args, "live", None),
        pace=getattr(args, "pace", None),
    )
    from psmc_hil.cli_signals import SignalStop
    from psmc_hil.gateway import run_gateway

    usage_errors, fault_errors = _gateway_error_kinds()
    try:
        return run_gateway(config, options, SignalStop())
    except usage_errors as exc:
        return _fail(f"psmc-hil: error: {exc}", EXIT_USAGE)
    except fault_errors as exc:
        return _fail(f"psmc-hil: {type(exc).__name__}: {exc}", EXIT_SAFE_STOP)


def _gateway_error_kinds() -> tuple[
    tuple[type[BaseException], ...], tuple[type[BaseException], ...]
]:
    """(errors that mean "bad input": exit 2, errors that mean a fault: exit 3)."""
    from drivers.errors import DriveConfigError, DriveError

    return (ConfigError, DriveConfigError, OSError), (HilError, DriveError, can.CanError)


def _replay(argv: list[str]) -> int:
    from psmc_hil.replay.cli import add_arguments, run

    parser = argparse.ArgumentParser(
        prog="psmc-hil replay",
        description="Analyse, plot, verify or export an MCAP log.",
        epilog=_REPLAY_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_arguments(parser)
    add_verbosity_arguments(parser)
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return _exit_code(exc)
    try:
        with console_logging(getattr(args, "verbose", 0), getattr(args, "quiet", 0)):
            return int(run(args))
    except (HilError, OSError) as exc:
        return _fail(f"psmc-hil replay: error: {exc}", EXIT_USAGE)
    except KeyboardInterrupt:
        return _fail("psmc-hil replay: interrupted", EXIT_INTERRUPTED)


def _exit_code(exc: SystemExit) -> int:
    return exc.code if isinstance(exc.code, int) else EXIT_USAGE


def _fail(line: str, code: int) -> int:
    print(" ".join(line.split()), file=sys.stderr)
    return code
