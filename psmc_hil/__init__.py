"""psmc-hil: PSMC drive gateway over CAN."""

import psmc_hil.native

psmc_hil.native.select()  # first: compiled or source for the hot path

__version__ = "0.1.0"
