# Request from the cycle coordinator to the trajectory service.
std_msgs/Header header
uint64 request_id
# grasp | unload | home | stop
string action
Grasp grasp
