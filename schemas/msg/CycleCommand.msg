# Start or stop loading; only the cycle coordinator may put this key.
std_msgs/Header header
# start | stop | pause | resume
string command
uint32 cycle
