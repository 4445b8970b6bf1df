std_msgs/Header header
# true engages the stop, false resets it.
bool engaged
string reason
