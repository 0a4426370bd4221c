"""The ``psmc-hil`` command line: argument parsing and exit codes only.

::

    psmc-hil --virtual                   the default virtual rig (configs/virtual.yaml), lockstep
    psmc-hil run --config FILE [--virtual] [--realtime] [--duration S] [--out FILE.mcap] [--seed N]
                 [--set KEY=VALUE ...]
    psmc-hil replay FILE.mcap [...]      post-analysis of a log (psmc_hil.replay.cli)
    psmc-hil check-config FILE           validate a configuration
    psmc-hil sweep --config FILE --grid KEY=V1,V2,... --out DIR [...]   (psmc_hil.sweep)
    psmc-hil --version

Exit codes:

- 0: done (also after SIGINT/SIGTERM, which the gateway turns into an orderly shutdown);
- 2: usage or configuration error: bad arguments, a configuration that fails to validate,
  a configuration the drives layer rejects (``drivers.errors.DriveConfigError``, e.g. a bus
  load above the ceiling), an input or output file or the CAN interface that cannot be
  opened (``OSError``, ``BusOpenError``);
  any error of ``psmc-hil replay``;
- 3: safe stop: the gateway's own safe stop, or any other error of the package's kinds
  (``HilError``, ``DriveError``, python-can's ``CanError``) escaping the gateway;
- 130: interrupted before the gateway could install its signal handlers.

Every expected failure prints one line to stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import can

import psmc_hil
from psmc_hil.config import load_config
from psmc_hil.config_model import Config
from psmc_hil.errors import ConfigError, HilError
from psmc_hil.options import RunOptions
from psmc_hil.overrides import add_override_argument, parse_assignments
from psmc_hil.sweep import add_sweep_command

EXIT_OK = 0
EXIT_USAGE = 2
EXIT_SAFE_STOP = 3
EXIT_INTERRUPTED = 130

DEFAULT_VIRTUAL_CONFIG = Path("configs") / "virtual.yaml"
"""``psmc-hil --virtual`` runs this file, looked up in the current directory, then in the
repository the package is installed from (editable install)."""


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
    except SystemExit as exc:  # argparse: --help, --version (0) and usage errors (2)
        return _exit_code(exc)
    try:
        if getattr(args, "handler", None) is not None:  # a command of its own module
            return int(args.handler(args))
        if args.command == "check-config":
            return _check_config(Path(args.file))
        if args.command == "run":
            return _run(args, Path(args.config), virtual=args.virtual)
        if args.default_virtual:
            return _run(args, find_default_virtual_config(), virtual=True)
    except ConfigError as exc:
        return _fail(str(exc), EXIT_USAGE)
    except KeyboardInterrupt:
        return _fail("psmc-hil: interrupted", EXIT_INTERRUPTED)
    parser.print_usage(sys.stderr)
    return _fail("psmc-hil: error: give a command, or --virtual", EXIT_USAGE)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``psmc-hil`` (``replay`` is listed, and parsed by its own)."""
    parser = argparse.ArgumentParser(
        prog="psmc-hil",
        description="PSMC drive gateway over CAN: run, replay, validate configurations.",
    )
    parser.add_argument("--version", action="version", version=f"psmc-hil {psmc_hil.__version__}")
    parser.add_argument(
        "--virtual",
        dest="default_virtual",
        action="store_true",
        help=f"run the default virtual rig ({DEFAULT_VIRTUAL_CONFIG}) in lockstep",
    )
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")

    run = commands.add_parser("run", help="run the gateway on a configuration")
    run.add_argument("--config", required=True, metavar="FILE", help="configuration (YAML)")
    run.add_argument(
        "--virtual",
        action="store_true",
        help="on the virtual rig (simulated drives and plant) instead of the configured bus",
    )
    run.add_argument(
        "--realtime",
        action="store_true",
        help="virtual rig on the wall clock, drives in their own process (default: lockstep)",
    )
    run.add_argument("--duration", type=float, metavar="S", help="override scenario.duration, s")
    run.add_argument("--out", type=Path, metavar="FILE.mcap", help="override log.path")
    run.add_argument("--seed", type=int, metavar="N", help="override scenario.seed")
    add_override_argument(run)

    commands.add_parser(
        "replay", help="analyse an MCAP log (see psmc-hil replay --help)", add_help=False
    )

    check = commands.add_parser("check-config", help="validate a configuration and exit")
    check.add_argument("file", metavar="FILE", help="configuration (YAML)")
    add_sweep_command(commands)
    return parser


def find_default_virtual_config() -> Path:
    """``configs/virtual.yaml`` in the current directory, else in the package's repository.

    :raises ConfigError: neither exists.
    """
    here = DEFAULT_VIRTUAL_CONFIG
    repository = Path(psmc_hil.__file__).resolve().parent.parent / DEFAULT_VIRTUAL_CONFIG
    for candidate in (here, repository):
        if candidate.is_file():
            return candidate
    raise ConfigError(
        f"{here}: not found here nor at {repository}; use psmc-hil run --config FILE --virtual"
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
    print(summary_line(config, str(path)))
    return EXIT_OK


def _run(args: argparse.Namespace, path: Path, *, virtual: bool) -> int:
    duration: float | None = getattr(args, "duration", None)
    seed: int | None = getattr(args, "seed", None)
    out: Path | None = getattr(args, "out", None)
    config = load_config(path, virtual=virtual)
    settings = parse_assignments(getattr(args, "set", None) or [])
    config = config.with_overrides(duration=duration, seed=seed, log_path=out, settings=settings)
    options = RunOptions(
        virtual=config.is_virtual,
        realtime=bool(getattr(args, "realtime", False)),
        duration=duration,
        out=out,
        seed=seed,
        progress=sys.stdout.isatty(),
    )
    from psmc_hil.cli_logging import console_logging
    from psmc_hil.cli_signals import SignalStop
    from psmc_hil.gateway import run_gateway

    usage_errors, fault_errors = _gateway_error_kinds()
    try:
        with console_logging(verbose=options.progress):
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
        prog="psmc-hil replay", description="Analyse, plot, verify or export an MCAP log."
    )
    add_arguments(parser)
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return _exit_code(exc)
    try:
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
