# A grasp in the crane base frame: where the grapple centre goes and how it is turned (eq. 2.5).
std_msgs/Header header
geometry_msgs/Point position
# Grapple yaw about the base z axis, radians: the tongs close across this direction.
float64 yaw
float64 quality
# The same grasp in the virtual image: pixel centre, angle (radians), pixel length.
float64 image_x
float64 image_y
float64 image_angle
float64 image_length
uint32 cluster_id
uint64 request_id
