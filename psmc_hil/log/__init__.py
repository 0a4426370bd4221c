"""MCAP logging of the gateway (DESIGN.md "MCAP log").

- :mod:`psmc_hil.log.schemas`: topics, ros2msg schema texts, :class:`CycleFlag`.
- :mod:`psmc_hil.log.cdr`: fixed-layout CDR encoders and their numpy layouts.
- :mod:`psmc_hil.log.records`: :class:`CycleRecord`, the state the loop fills each cycle.
- :mod:`psmc_hil.log.writer`: :class:`McapLogger`, the loop's side of the log.
- :mod:`psmc_hil.log.ring`: the shared-memory ring from the loop's process to the writer.
- :mod:`psmc_hil.log.writer_process`: the writer, ring to file and sinks.
- :mod:`psmc_hil.log.writer_host`: where the writer runs (its own process, or a thread).
- :mod:`psmc_hil.log.channels`: the log's channel ids and the ``/events`` record.
- :mod:`psmc_hil.log.mcapfile`: the chunked MCAP file the writer assembles.
- :mod:`psmc_hil.log.sinks`: what else the writer feeds (the live view's seam).
- :mod:`psmc_hil.log.tap`: :class:`TappedBus`, a python-can bus that logs its frames.
"""
