# One synchronised RGB-D frame: rgb8 colour, 32FC1 depth in metres (planar z, NaN = no return).
std_msgs/Header header
sensor_msgs/Image rgb
sensor_msgs/Image depth
sensor_msgs/CameraInfo info
