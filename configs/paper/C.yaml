# Table I, setting C, on the virtual rig: the paper's experiment (Section IV) with the
# Cartesian force limit F = 40 N (eq. 29c) together with the joints' torque limits (eq. 30).
#
# Setting C: PSMC with H >> B/K (Section III-E): accurate tracking and a
# smooth, overdamped recovery (Fig. 7(b), (c)).
#
# Everything else comes from ../virtual.yaml ("base", see docs/configuration.md): only the
# controller differs between A, B, C and D. The log goes to runs/C-<UTC time>.mcap.
base: ../virtual.yaml

controller:
  K: 80000.0                  # N/m
  B: 300.0                    # N·s/m
  L: 0.0                      # N/(m·s)
  H: 0.2                      # s
  limits:
    force_norm: 40.0          # N, eq. 29c
    joint_torque: true        # eq. 30 with joints[].torque_limit
