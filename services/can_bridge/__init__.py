"""CAN bridge: the CANopen master between the Zenoh setpoint streams and the crane's CAN bus."""
