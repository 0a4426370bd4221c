"""Virtual CAN bus, simulated CiA 402 drives and the manipulator plant."""
