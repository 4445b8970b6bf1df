# A safety fault raised by the CAN bridge or another actuator-side service.
std_msgs/Header header
string source
# stale_setpoint | setpoint_clamped | heartbeat_lost | estop | bus_error | ...
string code
string detail
bool active
