base: base-bad.yaml
bus:
  interface: socketcan
  channel: can0
