# The default virtual rig: `psmc-hil --virtual` runs this file in lockstep.
#
# The paper's experiment (Section IV) on simulated hardware: a 2-DOF planar parallel-link
# manipulator (five-bar) with two AC servo drives on harmonic drives, following the
# figure-eight; the actuator torque is cut from t = 1.8 s to t = 4.2 s; Table I setting D
# with the per-joint torque limits of eq. 30. Every key is described, with its unit and
# default, in docs/configuration.md.

# The CAN bus: the in-process virtual bus (python-can interface `virtual_bus`); the channel
# names the simulated CAN segment.
bus:
  interface: virtual_bus
  channel: rig0
  bitrate: 1000000            # bit/s

# The cyclic loop: T = 1 ms as in the paper (Section IV); the gateway produces SYNC itself.
loop:
  period: 0.001               # s
  sync: gateway

# The manipulator: the five-bar with the project's geometry for the paper's robot (the paper
# gives no dimensions): robot.five_bar left out takes psmc_hil.kinematics.PAPER_FIVE_BAR, and
# the figure-eight's centre psmc_hil.kinematics.PAPER_CENTER (values in docs/plant.md).
robot:
  kinematics: five_bar

# The two actuated joints, in Jacobian column order: a 17-bit encoder on each motor,
# a 100:1 harmonic drive, 30 N·m at the output axis.
joints:
  - name: left
    node_id: 1
    counts_per_rev: 131072    # increments per motor revolution (17 bit)
    gear_ratio: 100
    sign: 1
    offset: 0.0               # rad at the output axis
    torque_limit: 30.0        # N·m at the output axis (eq. 30)
  - name: right
    node_id: 2
    counts_per_rev: 131072
    gear_ratio: 100
    sign: 1
    offset: 0.0
    torque_limit: 30.0

# PSMC (eq. 29), Table I setting D; the allowable set is the per-joint torque box (eq. 30)
# only: no Cartesian force limit here (configs/paper/ adds F = 40 N).
controller:
  K: 80000.0                  # N/m
  B: 300.0                    # N·s/m
  L: 100000.0                 # N/(m·s)
  H: 0.2                      # s
  limits:
    force_norm: null          # N (eq. 29c); null: not applied
    joint_torque: true        # eq. 30 with joints[].torque_limit

# The paper's figure-eight (Section IV) around psmc_hil.kinematics.PAPER_CENTER.
# Λ = 6 s: the paper's text says 3 s, but its time marks (cut at 0.3Λ = 1.8 s and
# 0.7Λ = 4.2 s, rest after 7 s) need 6 s.
trajectory:
  kind: figure_eight
  Ax: 0.25                    # m
  Ay: 0.15                    # m
  Lambda: 6.0                 # s

# What happens: the run starts at rest at t = -1 s (before the figure-eight's start at
# -Λ/8 = -0.75 s) and ends at t = 8 s, covering the figure-eight (until 9Λ/8 = 6.75 s)
# and the resting state after 7 s. The torque is cut from 1.8 s to 4.2 s.
scenario:
  duration: 9.0               # s
  t0: -1.0                    # s, experiment time of the first cycle
  seed: 0
  events:
    - {kind: power_cut, start: 1.8, end: 4.2, mode: voltage}

# Host side of the drives: the project's simulated drive's EDS.
drives:
  eds: drives/psmc-sim-drive.eds

# The simulated hardware: the plant and the drives keep the defaults of virtual_bus
# (virtual_bus.plant.PlantParams: harmonic drives, ~10 N·m joint friction as in the paper).
rig: {}

# The MCAP log: log.path left out, so runs/virtual-<UTC time>.mcap under the directory
# psmc-hil is started in (--out FILE.mcap names another file).
log: {}
