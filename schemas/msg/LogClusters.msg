std_msgs/Header header
LogCluster[] clusters
# Index into clusters of the target (nearest the base origin); -1 when there are none.
int32 target_index
