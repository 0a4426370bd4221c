"""Host-side drive protocols (CANopen CiA 402)."""
