# A base with a bad value: errors name this file and line.
bus:
  interface: socketcan
  channel: can0
robot:
  kinematics: five_bar
joints:
  - name: left
    node_id: 1
    counts_per_rev: 131072
    gear_ratio: 100
    torque_limit: 30.0
  - name: right
    node_id: 2
    counts_per_rev: 131072
    gear_ratio: 100
    torque_limit: 30.0
controller:
  K: -5
  B: 300.0
  L: 0.0
  H: 0.2
trajectory:
  kind: figure_eight
