"""The live view of a run (DESIGN.md "Live view"): the Foxglove WebSocket server as a sink of
the log (:mod:`psmc_hil.live.server`), its address (:mod:`psmc_hil.live.address`), lockstep
paced to the wall clock (:mod:`psmc_hil.live.pacing`), and events echoed to ``logging`` as they
happen, off the loop (:mod:`psmc_hil.live.echo`).

Only :mod:`psmc_hil.live.server` needs the ``live`` extra (foxglove-sdk), and only when a
server is opened.
"""
