"""CiA 301 / CiA 402 definitions: object indices, COB-ID bases, states and commands.

Standard library only, and importing nothing of this project: the host driver (``drivers``),
the simulated drives (``virtual_bus``) and the log analysis (``psmc_hil.replay``) all read
their CANopen facts from here, so each is defined once.
"""
