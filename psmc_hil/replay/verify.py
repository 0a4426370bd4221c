"""``--verify``: re-run the control law over a log's inputs and compare with its outputs.

The law is rebuilt from the logged configuration (``psmc_hil.config`` record):
PSMC gains and period (eq. 29), the allowable set (eq. 29c norm ball and/or
the eq. 30 joint-torque box, intersected per eq. 31) and the kinematics. For
every logged cycle k it takes the logged inputs p, v, p_d, v_d and the
Jacobian recomputed from the logged q, steps the law from the state the
gateway had, and compares f*, f, κ, τ*, τ and the new state a(k), ∇a(k) with
the logged values.

The law is stepped through the gateway's own :class:`~psmc_hil.cycle.LawRun`, so
the rule for when it restarts from reset (a = ∇a = 0, proxy on the measured
position) is the loop's: at the first cycle the law runs, and at the first it
runs after one in which it did not. Which cycles the law did not run in is read
off the log (drives not enabled: DRIVES_NOT_ENABLED with zero outputs, κ = 1
and the state held); otherwise cycle k continues from the logged a(k−1), ∇a(k−1).

A lockstep run replays bit-exactly (deviation 0.0): the law is pure and the
log holds every input. ``psmc-hil replay --verify`` exits 1 when the largest
deviation exceeds the tolerance.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from psmc_hil.errors import HilError
from psmc_hil.log.schemas import CycleFlag
from psmc_hil.replay.analysis import CONFIG_RECORD

#: Compared outputs, in report order.
OUTPUTS = ("f_star", "f", "kappa", "tau_star", "tau", "a", "da")
#: Default tolerance on the absolute deviation of every output (N, N·m, N·s, 1).
DEFAULT_TOLERANCE = 1e-9


_PROGRESS_EVERY = 20_000


class VerifyError(HilError, ValueError):
    """The log cannot be verified (no configuration, law or kinematics not rebuildable)."""


@dataclass(frozen=True)
class Deviation:
    """Largest |recomputed − logged| of one output and the cycle where it occurred."""

    max_abs: float
    cycle: int | None


@dataclass(frozen=True)
class VerifyResult:
    """What ``--verify`` found.

    :param checked: cycles re-run.
    :param skipped: cycles in which the law did not run (drives not enabled).
    :param resets: restarts from a = ∇a = 0 (the first run and after each skip).
    :param deviations: per output name.
    :param tolerance: the tolerance applied.
    """

    checked: int
    skipped: int
    resets: int
    deviations: dict[str, Deviation] = field(default_factory=dict)
    tolerance: float = DEFAULT_TOLERANCE

    @property
    def max_deviation(self) -> float:
        """The largest deviation over all outputs (0.0 when nothing was checked)."""
        return max((d.max_abs for d in self.deviations.values()), default=0.0)

    @property
    def ok(self) -> bool:
        """Whether every deviation is within the tolerance."""
        return self.max_deviation <= self.tolerance

    def describe(self) -> str:
        """Several lines for the terminal: verdict first, then each output's deviation."""
        verdict = (
            "bit-exact"
            if self.max_deviation == 0.0
            else ("within tolerance" if self.ok else "DEVIATES")
        )
        lines = [
            f"verify: {verdict}: max deviation {self.max_deviation:.3g} "
            f"(tolerance {self.tolerance:g}) over {self.checked} cycles; "
            f"{self.skipped} without the law, {self.resets} resets"
        ]
        for name, dev in self.deviations.items():
            where = f" at cycle {dev.cycle}" if dev.cycle is not None and dev.max_abs > 0 else ""
            lines.append(f"  {name:<9} {dev.max_abs:.3g}{where}")
        return "\n".join(lines)


@dataclass(frozen=True)
class Rebuilt:
    """The law and kinematics of a logged configuration.

    :param law: a ``psmc_hil.control.Psmc``.
    :param jacobian: q → J (n rows of m entries), the configured kinematics.
    """

    law: Any
    jacobian: Callable[[tuple[float, ...]], Any]


def rebuild(metadata: dict[str, dict[str, str]], n: int) -> Rebuilt:
    """Rebuild the law and the kinematics from a log's ``psmc_hil.config`` record.

    :param metadata: the log's metadata records.
    :param n: Cartesian dimensions of the logged states.
    :raises VerifyError: the log has no configuration.
    :raises ConfigError: the logged configuration does not validate.
    """
    from psmc_hil.config import parse_config

    text = metadata.get(CONFIG_RECORD, {}).get("yaml")
    if not text:
        raise VerifyError(
            f"the log has no {CONFIG_RECORD} metadata: nothing to rebuild the law from"
        )
    config = parse_config(text, source_name="logged configuration", check_files=False)
    law = config.build_law(n)
    # The gateway's kinematics: a singular pose is the loop's watchdog, not the model's.
    kinematics = config.robot.build_for_check()

    def jacobian(q: tuple[float, ...]) -> Any:
        # The same J as the loop's forward_jacobian_and_singularity, to the last bit.
        return kinematics.forward_and_jacobian(q)[1]

    return Rebuilt(law=law, jacobian=jacobian)


def verify(
    log: Any,
    tolerance: float = DEFAULT_TOLERANCE,
    progress: Callable[[int, int], None] | None = None,
) -> VerifyResult:
    """Re-run the law over every logged cycle (see the module doc).

    :param log: a ``LogData`` with ``states`` and ``metadata``.
    :param tolerance: largest acceptable absolute deviation.
    :param progress: called as ``progress(cycles_done, cycles_total)`` now and then.
    :raises VerifyError: no states or no configuration in the log.
    :raises ConfigError: the logged configuration does not validate.
    """
    from psmc_hil.control import PsmcState
    from psmc_hil.cycle import LawRun

    s = log.states
    if len(s) == 0:
        raise VerifyError("the log has no cycle states to verify")
    p = np.asarray(s["p"], dtype=np.float64)
    built = rebuild(log.metadata, p.shape[1] if p.ndim == 2 else 1)
    run = LawRun(built.law)
    # Plain lists of floats: the law runs on Python floats, and indexing lists is cheap.
    columns = {name: _rows(s[name]) for name in ("q", "p", "v", "p_d", "v_d")}
    logged = {name: _rows(s[name]) for name in OUTPUTS}
    flags = np.asarray(s["flags"], dtype=np.int64).tolist()
    cycles = np.asarray(s["cycle"], dtype=np.int64).tolist()
    worst = {name: Deviation(0.0, None) for name in OUTPUTS}
    checked = skipped = resets = 0
    total = len(flags)
    for k in range(total):
        if progress is not None and k % _PROGRESS_EVERY == 0:
            progress(k, total)
        if _law_idle(k, flags, logged):
            skipped += 1
            run.idle()
            continue
        if k > 0:  # the state the gateway had: robust to cycles missing from the log
            run.resume(PsmcState(a=logged["a"][k - 1], da=logged["da"][k - 1]))
        p_k, v_k, p_d_k, v_d_k = (columns[name][k] for name in ("p", "v", "p_d", "v_d"))
        out = run.step(p_k, v_k, p_d_k, v_d_k, built.jacobian(columns["q"][k]))
        resets += run.reset_now
        checked += 1
        for name, value in _deviations(out, logged, k).items():
            if value > worst[name].max_abs:
                worst[name] = Deviation(value, int(cycles[k]))
    return VerifyResult(checked, skipped, resets, worst, tolerance)


def _rows(column: Any) -> list[tuple[float, ...]]:
    """One tuple of floats per cycle (a scalar field gives 1-tuples)."""
    array = np.asarray(column, dtype=np.float64)
    return [tuple(row) for row in array.reshape(array.shape[0], -1).tolist()]


def _law_idle(k: int, flags: list[int], logged: dict[str, list[tuple[float, ...]]]) -> bool:
    """The loop's "drives not enabled" branch: zero outputs, κ = 1, state held."""
    if not flags[k] & CycleFlag.DRIVES_NOT_ENABLED:
        return False
    zero = all(not any(logged[name][k]) for name in ("f_star", "f", "tau_star", "tau"))
    if not zero or logged["kappa"][k] != (1.0,):
        return False
    if k == 0:
        return not any(logged["a"][0]) and not any(logged["da"][0])
    return logged["a"][k] == logged["a"][k - 1] and logged["da"][k] == logged["da"][k - 1]


def _deviations(out: Any, logged: dict[str, list[tuple[float, ...]]], k: int) -> dict[str, float]:
    """max |recomputed − logged| per output at cycle k; inf where either side is NaN."""
    values: dict[str, Sequence[float]] = {
        "f_star": out.f_star,
        "f": out.f,
        "kappa": (out.kappa,),
        "tau_star": out.tau_star,
        "tau": out.tau,
        "a": out.state.a,
        "da": out.state.da,
    }
    result = {}
    for name in OUTPUTS:
        worst = 0.0
        for mine, theirs in zip(values[name], logged[name][k], strict=True):
            d = abs(mine - theirs)
            if d != d:
                d = math.inf
            worst = max(worst, d)
        result[name] = worst
    return result
