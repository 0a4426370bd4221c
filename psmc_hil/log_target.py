"""The file a run logs to: ``--out`` or the ``log.path`` template, checked before anything opens.

Rules (DESIGN.md "Usability"), the same for ``--out`` and for ``log.path``:

- the name ends in ``.mcap`` (a log written into ``x.csv`` is a trap for whoever opens it);
- then the rule of every output file (:mod:`psmc_hil.output_file`), with the run's inputs:
  the configuration file, an EDS of the drives or of the simulated rig. A ``base`` file of the
  configuration is YAML, which the suffix rule already keeps out.

A refusal is a :class:`~psmc_hil.errors.ConfigError`: one line, exit 2, nothing has moved.
"""

from __future__ import annotations

from collections.abc import Iterator
from datetime import datetime
from pathlib import Path

from psmc_hil.config_model import Config
from psmc_hil.errors import ConfigError
from psmc_hil.output_file import output_problem

LOG_SUFFIX = ".mcap"


def run_inputs(config: Config) -> Iterator[Path]:
    """The files the run reads: the configuration, the drives' EDS, the simulated drives' EDS."""
    yield config.source_path
    if config.drives.eds is not None:
        yield Path(config.drives.eds)
    if config.rig is not None:
        for drive in config.rig.drives:
            yield Path(drive.eds)


def log_target(config: Config, started: datetime, out: Path | None, *, force: bool) -> Path:
    """The checked log file of a run that starts at ``started``.

    :param out: ``--out``; ``None``: ``log.path`` with its placeholders filled in.
    :param force: write over an existing file (never over an input of the run).
    :raises ConfigError: the path breaks one of the module's rules.
    """
    path = out if out is not None else config.output_path(started)
    source = "--out" if out is not None else "log.path"
    if path.suffix.lower() != LOG_SUFFIX:
        raise ConfigError(f"{source} {path}: a log file must end in {LOG_SUFFIX}")
    problem = output_problem(path, run_inputs(config), force=force, option=source)
    if problem is not None:
        raise ConfigError(problem)
    return path
