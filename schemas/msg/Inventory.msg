std_msgs/Header header
uint32 cycles
uint32 grasps_attempted
uint32 grasps_succeeded
uint32 logs_loaded
float64[] cycle_times
