# A safety fault raised by the CAN bridge or another actuator-side service.
std_msgs/Header header
string source
# stale_setpoint | setpoint_clamped | heartbeat_lost | estop | bus_error | ...
string code
# what it concerns, where one code can be active for several at once: the node for
# heartbeat_lost ("" for the others)
string subject
string detail
bool active
