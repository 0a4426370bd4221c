"""MCAP logging of the gateway (DESIGN.md "MCAP log").

- :mod:`psmc_hil.log.schemas`: topics, ros2msg schema texts, :class:`CycleFlag`.
- :mod:`psmc_hil.log.cdr`: fixed-layout CDR encoders and their numpy layouts.
- :mod:`psmc_hil.log.records`: :class:`CycleRecord`, the state the loop fills each cycle.
- :mod:`psmc_hil.log.writer`: :class:`McapLogger`, the queue and the writer thread.
- :mod:`psmc_hil.log.mcapfile`: the chunked MCAP file the writer thread assembles.
- :mod:`psmc_hil.log.tap`: :class:`TappedBus`, a python-can bus that logs its frames.
"""
