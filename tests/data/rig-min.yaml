# Minimal virtual rig for the interoperability tests (tests/test_interop_canopen.py):
# two simulated drives, the paper's plant, watchdogs loose enough for a wall-clock test.
joints:
  - {name: left, node_id: 1, counts_per_rev: 131072, gear_ratio: 100, sign: 1, offset: 0.0, torque_limit: 30.0}
  - {name: right, node_id: 2, counts_per_rev: 131072, gear_ratio: 100, sign: 1, offset: 0.0, torque_limit: 30.0}
rig:
  start: [0.0, 0.46]
  drives:
    - {sync_timeout: 0.05, command_timeout: 0}
    - {sync_timeout: 0.05, command_timeout: 0}
