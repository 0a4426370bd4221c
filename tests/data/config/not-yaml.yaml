bus: [interface: socketcan
  channel: can0
