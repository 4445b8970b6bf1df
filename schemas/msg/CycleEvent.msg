# A transition or abort of the loading cycle state machine.
std_msgs/Header header
uint32 cycle
string from_state
string to_state
# transition | abort | retry | timeout | done
string kind
string reason
uint32 attempt
