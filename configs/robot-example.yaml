# A physical robot: two CiA 402 AC servo drives on SocketCAN can0.
#
#   psmc-hil check-config configs/robot-example.yaml     validate, touch nothing
#   psmc-hil run --config configs/robot-example.yaml     run on the hardware
#   psmc-hil run --config configs/robot-example.yaml --virtual
#                                                         the same file on the virtual rig first
#
# Copy this file and edit it for your machine; every key is described, with its unit and
# default, in docs/configuration.md. Keys left out take their defaults.
#
# BEFORE ENABLING TORQUE (the gateway enables the drives at the end of bring-up):
#   1. Emergency stop: a hardware E-stop that cuts the power stage, within reach, tested.
#   2. The arm is clear of obstacles and people over its whole workspace; it can move as
#      soon as the drives are enabled.
#   3. Check signs and scaling before the arm can move under its own power. A CiA 402 drive
#      cannot reach 'switched on' without its DC-link voltage, so bring-up needs the power
#      stage on: make the first run with every torque_limit below the joint's friction (a
#      few N·m) and the "hold" trajectory, move the arm by hand, and check that the logged q
#      moves the right way (sign) by the right amount (counts_per_rev, gear_ratio, offset):
#      `psmc-hil replay runs/<file>.mcap` (docs/hardware.md, "Before enabling torque").
#   4. Torque limits: torque_limit below what the mechanics and the drives' own 0x6072 allow;
#      start low (a few N·m) and raise it once the behaviour is verified.
#   5. Start with the "hold" trajectory at a point well inside the workspace and near the
#      pose the arm rests in; only then try the figure-eight.
#   6. The bus: only the gateway's drives on it, the bit rate below, 120 Ω at both ends.

# The CAN interface. Bring it up first (needs root or CAP_NET_ADMIN):
#   sudo ip link set can0 type can bitrate 1000000 restart-ms 100
#   sudo ip link set can0 up
#   ip -details -statistics link show can0        # state ERROR-ACTIVE, no bus-off
# The bit rate is set by `ip link`; the value here must match it (the gateway uses it for
# the bus-load check and the frame timing).
bus:
  interface: socketcan
  channel: can0
  bitrate: 1000000            # bit/s
  options: {}                 # extra python-can arguments, e.g. {receive_own_messages: false}

# The cyclic loop and its real-time options. priority/mlockall/cpu need permission
# (root, or CAP_SYS_NICE + a memlock limit: `ulimit -l unlimited`); when not permitted the
# gateway says so in one line and runs without them.
loop:
  period: 0.001               # s, T = 1 ms (the paper's sampling interval)
  sync: gateway               # gateway: the loop sends SYNC; kernel: python-can send_periodic
                              # (SocketCAN BCM) sends it
  feedback_deadline: 0.00055  # s after SYNC: wait this long for both drives' TPDO1
  sleep_margin: 0.0002        # s: wake this early, then spin to the deadline
  spin: true
  priority: 80                # SCHED_FIFO 1..99; null: the normal scheduler
  mlockall: true              # lock memory: no page faults inside the loop
  cpu: 1                      # pin the loop to this CPU (isolate it with isolcpus=1); null: any

# The manipulator's kinematics. Measure the real link lengths (axis to axis), m.
robot:
  kinematics: five_bar
  five_bar:
    base_separation: 0.15     # m, distance between the two motor axes
    proximal: [0.35, 0.35]    # m, motor axis → elbow axis (left, right)
    distal: [0.55, 0.55]      # m, elbow axis → end-effector axis (left, right)

# One entry per actuated joint, in Jacobian column order (left motor first).
#
# node_id: the drive's CANopen node id (set on the drive: rotary switch or its tool).
# counts_per_rev: encoder increments per MOTOR revolution (17-bit encoder: 131072); check
#   it in the drive's documentation or its position factor 0x6091/0x608F.
# gear_ratio: motor revolutions per OUTPUT revolution (harmonic drive 100:1 → 100).
# sign: +1 when a positive increment turns the joint counter-clockwise seen from above
#   (the kinematics' positive direction), else -1. Check: power stage off, turn the joint
#   counter-clockwise by hand, the logged q of that joint must grow.
# offset: the joint angle (rad, from +x, at the output axis) where the encoder reads 0:
#   q = sign · 2π · increments / (counts_per_rev · gear_ratio) + offset.
#   Measure it: power stage off, put the joint in a known angle q_ref (e.g. against a jig or
#   a mechanical stop of known angle), read the position actual 0x6064 (increments n, e.g.
#   from the log), and set offset = q_ref − sign · 2π · n / (counts_per_rev · gear_ratio).
#   With an absolute multi-turn encoder this holds across power cycles; with an incremental
#   one, home the drive first.
# torque_limit: N·m at the output axis, per joint (the allowable set of eq. 30); the driver
#   also writes it to the drive's max torque 0x6072 at bring-up.
# efficiency: gear efficiency in (0, 1]: output torque = motor torque · gear_ratio · efficiency.
joints:
  - name: left
    node_id: 1
    counts_per_rev: 131072
    gear_ratio: 100
    sign: 1
    offset: 0.0               # rad — MEASURE IT (see above)
    torque_limit: 5.0         # N·m — start low
    efficiency: 1.0
  - name: right
    node_id: 2
    counts_per_rev: 131072
    gear_ratio: 100
    sign: 1
    offset: 0.0               # rad — MEASURE IT
    torque_limit: 5.0         # N·m — start low
    efficiency: 1.0

# PSMC (eq. 29), Table I setting C (accurate tracking, overdamped recovery).
controller:
  K: 80000.0                  # N/m
  B: 300.0                    # N·s/m
  L: 0.0                      # N/(m·s)
  H: 0.2                      # s
  limits:
    force_norm: 40.0          # N at the end effector (eq. 29c); null: no Cartesian limit
    joint_torque: true        # eq. 30 with joints[].torque_limit; keep it on

# First runs: hold one point well inside the workspace (m). The figure-eight of the paper:
#   trajectory: {kind: figure_eight, Ax: 0.25, Ay: 0.15, Lambda: 6.0, center: [0.0, 0.46]}
trajectory:
  kind: hold
  point: [0.0, 0.46]          # m

# How long to run. Hardware events (power_cut, wall, ...) exist only on the virtual rig;
# a jump of the commanded position works here too, e.g.
#   events: [{kind: jump, t: 3.0, offset: [0.02, 0.0]}]
scenario:
  duration: 10.0              # s
  t0: 0.0                     # s, experiment time of the first cycle
  seed: 0
  events: []

# The drives. eds: the vendor's EDS file (relative to this file), e.g. drives/vendor.eds;
# null: the driver's built-in object dictionary of the standard CiA 402 objects.
drives:
  eds: null
  tpdo2: false                # also map TPDO2 (velocity actual 0x606C)
  heartbeat_period: 0.05      # s, written to 0x1017 (whole ms)
  heartbeat_timeout: 0.15     # s without a heartbeat → drive lost → safe stop
  sdo_timeout: 0.5            # s per SDO transfer during bring-up
  bootup_timeout: 2.0         # s to wait for the boot-up message after NMT reset
  step_timeout: 1.0           # s per bring-up step (mode, state transitions)
  on_fault: safe_stop         # a drive fault stops everything; `reset` tries a fault reset
  reset_retries: 3
  bus_load_ceiling: 0.8       # refuse a configuration whose worst-case bus load is above 80 %

# The watchdogs: any of them trips the safe stop (zero torque, drives disabled, exit 3).
watchdogs:
  feedback_missing_cycles: 3  # cycles without a drive's feedback
  max_motor_speed: 650.0      # rad/s at the motor (≈ 6200 rpm): a faster encoder step is a glitch
  overrun_streak: 20          # consecutive cycles whose commands missed the next SYNC
  singularity_min: 0.05       # kinematic conditioning below this → stop

# The MCAP log: everything, every frame. path left out: runs/{name}-{time}.mcap under the
# directory psmc-hil is started in; a path written here is relative to this file.
log:
  queue_size: 65536
  flush_interval: 0.25        # s; a crash loses at most this much
