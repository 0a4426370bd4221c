# The default virtual rig for `psmc-hil run --config configs/virtual-realtime.yaml --virtual
# --realtime`: configs/virtual.yaml with the loop thread on SCHED_FIFO and its memory locked.
# On a shared machine this keeps other processes from delaying the loop past the feedback
# deadline (README, "Performance"); without the permission (root or CAP_SYS_NICE / a memlock
# limit) each setting is skipped with a warning.
base: virtual.yaml
loop:
  priority: 50
  mlockall: true
