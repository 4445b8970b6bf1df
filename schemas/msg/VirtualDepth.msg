# A virtual depth image of the target pile rendered for grasp inference (3.3).
std_msgs/Header header
# 32FC1 depth in metres, 300x300.
sensor_msgs/Image depth
sensor_msgs/CameraInfo info
# Optical frame (z forward, x right, y down) of the virtual camera in the crane base frame.
geometry_msgs/Pose camera_pose
uint32 cluster_id
# Several views of one pile share cluster_id and view_count; their grasps are averaged.
uint32 view_index
uint32 view_count
# Identifies the render request so answers can be matched to it.
uint64 request_id
