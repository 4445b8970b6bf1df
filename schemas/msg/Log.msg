# One log in the crane base frame (x forward, z up, origin at the slew axis on the ground).
uint32 id
# Centroid and orientation; the log's x axis runs along its length.
geometry_msgs/Pose pose
# Orientation as XYZ Tait-Bryan angles (eq. 3.2): R = Rz(yaw) Ry(pitch) Rx(roll), radians.
float64 roll
float64 pitch
float64 yaw
float64 length
float64 diameter
# 0..1: how much of the log was seen and how well the cylinder fit it.
float64 confidence
# 0..1: visible fraction of the log's estimated length.
float64 visible_fraction
