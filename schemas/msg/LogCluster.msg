uint32 id
# Mean of the member logs' centroids (3.2).
geometry_msgs/Point centre
float64 distance_to_base
Log[] logs
