"""psmc-hil: PSMC drive gateway over CAN."""

__version__ = "0.1.0"
