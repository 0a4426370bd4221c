"""The cycle states of a log as one flat table: one row per cycle, one column per component.

Column names (``psmc_hil.log.schemas.CYCLE_STATE_FIELDS`` flattened):

- scalar fields as they are: ``cycle``, ``t`` (experiment time, s), ``stamp_ns`` (log time),
  ``kappa``, ``lateness_ns``, ``compute_ns``, ``feedback_ns``, ``flags``;
- Cartesian vectors (n components) with the axis: ``p_x``, ``p_y``, ``v_x``, ``p_d_y``,
  ``f_star_x``, ``a_y``, ...;
- joint vectors (m components) with the joint's name from the logged configuration:
  ``q_left``, ``tau_right``, ``statusword_left``, ...; numbered from 1 (``tau_1``) when the
  log has no configuration or its names are not unique.

Units as in ``CYCLE_STATE_FIELDS`` (SI, raw drive units for ``*_raw``). Used by
``psmc_hil.open_log`` and ``psmc-hil replay --export parquet|csv-state``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from psmc_hil.errors import HilError
from psmc_hil.log import schemas
from psmc_hil.replay.analysis import logged_config
from psmc_hil.replay.logdata import LogData

if TYPE_CHECKING:
    import pandas as pd

#: Axis names of the Cartesian components.
AXES = ("x", "y", "z")


def joint_names(log: LogData) -> list[str]:
    """The joints' names from the logged configuration, else ``1``, ``2``, ..."""
    joints = logged_config(log.metadata).get("joints")
    names = [j.get("name") for j in joints] if isinstance(joints, list) else []
    numbered = [str(i + 1) for i in range(log.m)]
    if len(names) != log.m or not all(isinstance(n, str) and n for n in names):
        return numbered
    return names if len(set(names)) == len(names) else numbered


def state_columns(log: LogData) -> dict[str, np.ndarray[Any, Any]]:
    """Column name → values (contiguous arrays), in field order."""
    states = log.states
    joints = joint_names(log)
    columns: dict[str, np.ndarray[Any, Any]] = {}
    for name, _typ, kind, _unit in schemas.CYCLE_STATE_FIELDS:
        values = states[name]
        if kind == "1":
            columns[name] = np.ascontiguousarray(values)
        else:
            suffixes = AXES[: log.n] if kind == "n" else joints
            for i, suffix in enumerate(suffixes):
                columns[f"{name}_{suffix}"] = np.ascontiguousarray(values[:, i])
        if name == "t":
            columns["stamp_ns"] = np.ascontiguousarray(states["stamp_ns"])
    return columns


class MissingExtraError(HilError, ImportError):
    """An optional dependency is not installed; the message says which extra brings it."""


def require(module: str, extra: str = "api") -> Any:
    """Import ``module`` or raise :class:`MissingExtraError` naming the extra."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise MissingExtraError(
            f"{module} is not installed: pip install 'psmc-hil[{extra}]'"
        ) from None


def state_frame(log: LogData) -> pd.DataFrame:
    """:func:`state_columns` as a pandas DataFrame (needs the ``api`` extra)."""
    frame: pd.DataFrame = require("pandas").DataFrame(state_columns(log))
    return frame


#: ``replay --export`` formats of the state table.
STATE_FORMATS = ("parquet", "csv-state")


def export_states(log: LogData, fmt: str, out: str) -> int:
    """Write the state table as Parquet (pyarrow) or CSV; returns the number of rows."""
    table = state_frame(log)
    if fmt == "parquet":
        require("pyarrow")
        table.to_parquet(out, index=False)
    else:
        table.to_csv(out, index=False)
    return len(table)
