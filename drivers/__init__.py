"""Host-side drive protocols (CANopen CiA 402)."""

import psmc_native

psmc_native.select()  # first: compiled or source for the hot path
