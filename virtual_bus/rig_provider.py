"""The virtual rig as the gateway reaches it: entry point ``virtual`` of group ``psmc_hil.rigs``.

:data:`PROVIDER` implements ``psmc_hil.rig_seam.RigProvider`` (structurally; this package does
not import the gateway's shell): reading the ``rig:`` section (:class:`virtual_bus.spec.RigSpec`),
the plant's masses at a pose, the in-process lockstep rig (:class:`LockstepRig`), the command of
the real-time rig's processes (``python -m virtual_bus``) and what a channel names.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from virtual_bus.behind import read_behind
from virtual_bus.channel import is_broker_channel
from virtual_bus.spec import RigSpec

if TYPE_CHECKING:  # the simulation itself is imported when a rig is built, not to read one
    from virtual_bus.bus import VirtualBus
    from virtual_bus.drive import SimDrive
    from virtual_bus.medium import Medium
    from virtual_bus.rig import Rig


class LockstepRig:
    """The rig of one lockstep run: the medium, the drives and plant on it, the gateway's bus.

    :param settle_ns: simulated time :meth:`close` runs on first: on a real bus time goes on
        after the gateway lets go, and the drives' own watchdogs act on what the shutdown
        could not reach (a silent node).
    """

    def __init__(self, medium: Medium, rig: Rig, bus: VirtualBus, settle_ns: int) -> None:
        self.medium = medium
        self.bus = bus
        self._rig = rig
        self._settle_ns = settle_ns

    @property
    def drives(self) -> tuple[SimDrive, ...]:
        """The simulated drives (their state can be read after the run)."""
        return self._rig.drives

    def start_scenario(self, origin_ns: int) -> None:
        """Start the timed faults and plant events; ``origin_ns`` is scenario time 0."""
        self._rig.start_scenario(origin_ns)

    def close(self) -> None:
        """Run on ``settle_ns``, then close the drives and the medium."""
        self.medium.advance_to(self.medium.now_ns() + self._settle_ns)
        self._rig.close()
        self.medium.close()


class VirtualRigProvider:
    """The project's virtual rig behind the gateway's seam (``psmc_hil.rig_seam``)."""

    def read_spec(self, config: Mapping[str, Any], *, base_dir: Path | None) -> RigSpec:
        """:meth:`RigSpec.from_config_mapping`; raises :class:`~virtual_bus.errors.SpecError`
        (a ``ValueError`` with ``path`` and ``problem``)."""
        return RigSpec.from_config_mapping(config, base_dir=base_dir)

    def is_broker_channel(self, channel: object) -> bool:
        """:func:`virtual_bus.channel.is_broker_channel`."""
        return is_broker_channel(channel)

    def joint_masses(
        self, spec: RigSpec, q: tuple[float, float]
    ) -> tuple[tuple[float, float], float]:
        """(inertia at each joint, kg·m²; point mass at the tool, kg) of the plant at ``q``."""
        from virtual_bus.plant import FiveBarPlant

        body = FiveBarPlant(spec.plant, q)
        return body.joint_inertia, body.tip_mass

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
        """A lockstep medium with the rig's bus faults, the rig on it, and a bus for the host."""
        from virtual_bus.bus import VirtualBus
        from virtual_bus.rig import Rig, create_medium

        medium = create_medium(spec, seed=seed, name=channel, bitrate=bitrate)
        rig = Rig.build(medium, spec, start=start)
        return LockstepRig(medium, rig, VirtualBus(channel=channel, medium=medium), settle_ns)

    def command(self) -> list[str]:
        """``python -m virtual_bus`` with this interpreter."""
        return [sys.executable, "-m", "virtual_bus"]

    def read_behind(self, path: str) -> list[tuple[int, int]]:
        """:func:`virtual_bus.behind.read_behind`."""
        return read_behind(path)


#: The object the entry point names.
PROVIDER = VirtualRigProvider()
