# Open/close command for the grapple tongs (open-loop on the real machine).
std_msgs/Header header
uint8 OPEN=0
uint8 CLOSE=1
uint8 HOLD=2
uint8 command
