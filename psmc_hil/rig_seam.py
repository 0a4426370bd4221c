"""The one seam between the gateway and the virtual rig: entry point ``psmc_hil.rigs:virtual``.

The gateway never imports the simulated hardware. ``virtual_bus`` registers its
:class:`RigProvider` under that entry point (pyproject.toml; ``pip install`` makes it
visible), and :func:`virtual_rig` loads it on first use. Everything the gateway needs of the
rig passes here: reading the ``rig:`` section, the plant at the start pose (the gains'
plausibility check), the lockstep rig, the command that starts the real-time rig, and what a
``virtual_bus`` channel names. The Protocols below are the types that cross the seam.

A provider is handed back only what it made itself (a spec from :meth:`RigProvider.read_spec`).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from importlib.metadata import entry_points
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, cast

from psmc_hil.clock import SimulatedMedium
from psmc_hil.errors import ConfigError

if TYPE_CHECKING:  # annotations only: reading a configuration stays light
    import can

    from psmc_hil.kinematics import FiveBarGeometry

#: Entry-point group of the simulated rigs, and the name of the project's own.
RIGS_GROUP = "psmc_hil.rigs"
VIRTUAL_RIG = "virtual"


class SimulatedDrive(Protocol):
    """What the gateway reads of one simulated drive of a rig spec."""

    @property
    def node_id(self) -> int: ...

    @property
    def rated_torque(self) -> float:
        """Motor rated torque 0x6076, N·m."""
        ...

    @property
    def eds(self) -> Path: ...


class SimulatedPlant(Protocol):
    """What the gateway reads of the simulated plant's parameters."""

    @property
    def geometry(self) -> FiveBarGeometry: ...

    @property
    def coulomb_friction(self) -> float:
        """N·m at each joint."""
        ...


class RigSpec(Protocol):
    """A validated ``rig:`` section (with the joints and scenario it was read with)."""

    @property
    def drives(self) -> Sequence[SimulatedDrive]:
        """One per joint, in ``joints:`` order."""
        ...

    @property
    def plant(self) -> SimulatedPlant: ...

    @property
    def start(self) -> tuple[float, float] | None:
        """Start point of the tool, m; ``None``: the trajectory's first point."""
        ...


class LockstepMedium(SimulatedMedium, Protocol):
    """The lockstep rig's simulated bus: its clock, and its load at the end of the run."""

    def load_report(self) -> object: ...


class LockstepRig(Protocol):
    """The in-process rig of one lockstep run: its bus and medium, the drives and the plant."""

    @property
    def bus(self) -> can.BusABC:
        """The gateway's python-can bus on the rig's medium."""
        ...

    @property
    def medium(self) -> LockstepMedium: ...

    def start_scenario(self, origin_ns: int) -> None:
        """Start the timed faults and plant events, ``origin_ns`` being scenario time 0."""
        ...

    def close(self) -> None:
        """Let the drives run on a while (as on a real bus), then close drives and medium."""
        ...


class RigProvider(Protocol):
    """The simulated rig as the gateway uses it."""

    def read_spec(self, config: Mapping[str, Any], *, base_dir: Path | None) -> RigSpec:
        """Read and check the rig from a whole resolved configuration mapping.

        :raises ValueError: a bad value; with ``path`` and ``problem`` attributes (str) when
            it is located at a key.
        """
        ...

    def is_broker_channel(self, channel: object) -> bool:
        """Whether a ``virtual_bus`` channel names a broker's socket (else an in-process bus)."""
        ...

    def joint_masses(
        self, spec: RigSpec, q: tuple[float, float]
    ) -> tuple[tuple[float, float], float]:
        """(inertia at each joint, kg·m²; the tool's point mass, kg) of the plant at ``q``."""
        ...

    def open_lockstep(
        self,
        spec: RigSpec,
        *,
        seed: int,
        channel: str,
        bitrate: int,
        start: tuple[float, float],
        settle_ns: int,
    ) -> LockstepRig:
        """Build the lockstep rig; :meth:`LockstepRig.close` runs it ``settle_ns`` on first."""
        ...

    def command(self) -> list[str]:
        """The argv prefix of the rig's own CLI (``serve``, ``drives``): the real-time rig."""
        ...

    def read_behind(self, path: str) -> list[tuple[int, int]]:
        """When the real-time rig fell behind real time: ``(start, length)`` ns on
        ``time.monotonic_ns()``, each a millisecond or more, from the file its broker wrote
        (``serve --behind-log``)."""
        ...


class RigUnavailableError(ConfigError):
    """The configuration asks for the virtual rig, and none is installed (no entry point)."""


@functools.cache
def virtual_rig() -> RigProvider:
    """The installed virtual rig (loaded once).

    :raises RigUnavailableError: no entry point ``virtual`` in group ``psmc_hil.rigs`` (the
        CLI's exit 2).
    """
    found = entry_points(group=RIGS_GROUP, name=VIRTUAL_RIG)
    if not found:
        raise RigUnavailableError(
            f"psmc-hil: error: the virtual rig is not installed (no entry point "
            f"{VIRTUAL_RIG!r} in group {RIGS_GROUP!r}): reinstall psmc-hil (pip install .)"
        )
    return cast(RigProvider, next(iter(found)).load())


def problem_location(exc: BaseException) -> tuple[str, str] | None:
    """(key path, problem) of an error of :meth:`RigProvider.read_spec`, if it is located."""
    path, problem = getattr(exc, "path", None), getattr(exc, "problem", None)
    if isinstance(path, str) and isinstance(problem, str):
        return path, problem
    return None
