"""Errors of the virtual hardware: one root, split by phase (STYLE.md habit 3)."""

from __future__ import annotations

import can


class VirtualBusError(can.CanError):
    """Root of every error ``virtual_bus`` raises on purpose (a python-can ``CanError``)."""


class VirtualBusInitializationError(VirtualBusError, can.CanInitializationError):
    """The bus, broker or rig could not be set up (bad channel, socket in use, bad spec)."""


class VirtualBusOperationError(VirtualBusError, can.CanOperationError):
    """An operation on a working bus failed (broker gone, bus shut down)."""


class SpecError(VirtualBusError, ValueError):
    """A rig, plant, drive or fault specification is invalid.

    :param path: dotted key path of the offending value, e.g. ``rig.plant.gear_ratio``.
    :param problem: what is wrong, in a few words.
    """

    def __init__(self, path: str, problem: str) -> None:
        super().__init__(f"{path}: {problem}")
        self.path = path
        self.problem = problem


class PlantError(VirtualBusOperationError):
    """The plant was driven outside what it models, or called with a bad argument.

    Raised for time going backwards, a bad joint index, a non-finite torque, and a pose where
    the mechanism leaves its working mode (singular or not closing; possible only with stops
    that do not exclude singular poses, or without stops). In the last case the
    plant keeps its state at the last good sub-step and raises again on every further
    :meth:`virtual_bus.plant.FiveBarPlant.advance_to`: a jammed mechanism.
    """
