"""Error hierarchy of the gateway: one root, split by phase (STYLE.md habit 3)."""

from __future__ import annotations


class HilError(Exception):
    """Root of every error psmc_hil raises on purpose."""


class ParameterError(HilError, ValueError):
    """A control, kinematics or trajectory parameter is out of its domain.

    The message names the parameter.
    """


class NonFiniteInputError(HilError, ArithmeticError):
    """An input to the pure core (p, v, p_d, v_d, J, q) is NaN or infinite.

    Raised before any output is produced; the controller state is unchanged.
    """


class KinematicsError(HilError, ValueError):
    """A pose the kinematics cannot serve."""


class UnreachablePoseError(KinematicsError):
    """The pose is outside the workspace (no assembly closes)."""


class SingularPoseError(KinematicsError):
    """The pose is at or too near a singularity for the Jacobian to be trusted."""


class ConfigError(HilError, ValueError):
    """A configuration file failed to load or validate. ``str()`` is the one-line message."""


class BusOpenError(HilError, OSError):
    """The configured CAN interface cannot be opened (no such device, no permission, no driver).

    Nothing has moved yet: like a file that cannot be opened, it exits 2, not 3 (safe stop).
    """


class LogWriteError(HilError, OSError):
    """The log file cannot be created or written. ``str()`` is one line naming the file."""


class CdrError(HilError, ValueError):
    """A CDR payload does not match the schema (too short, bad header, bad length)."""
