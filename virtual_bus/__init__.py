"""Virtual CAN bus, simulated CiA 402 drives and the manipulator plant."""

import psmc_native

psmc_native.select()  # first: compiled or source for the hot path
