"""Host-side drive protocols (CANopen CiA 402)."""

import psmc_hil.native

psmc_hil.native.select()  # first: compiled or source for the hot path
