# Table I, setting B, on the virtual rig: the paper's experiment (Section IV) with the
# Cartesian force limit F = 40 N (eq. 29c) together with the joints' torque limits (eq. 30).
#
# Setting B: force-limited PD tuned for smoothness (H = B/K = 0.2 s):
# smooth recovery, but poor tracking and a noisy force (magnified velocity noise).
# check-config warns about controller.B, and rightly: B·T = 16 kg is far above the moving
# mass (about 3.3 kg along the lightest axis), so the loop without its limits is unstable at
# T = 1 ms and the force chatters against F. That is the paper's "undesirable noisy sound";
# the setting is kept as the paper's.
#
# Everything else comes from ../virtual.yaml ("base", see docs/configuration.md): only the
# controller differs between A, B, C and D. The log goes to runs/B-<UTC time>.mcap.
base: ../virtual.yaml

controller:
  K: 80000.0                  # N/m
  B: 16000.0                  # N·s/m
  L: 0.0                      # N/(m·s)
  H: 0.2                      # s
  limits:
    force_norm: 40.0          # N, eq. 29c
    joint_torque: true        # eq. 30 with joints[].torque_limit
