# Ask the virtual rendering service to render one pile.
std_msgs/Header header
uint64 request_id
LogCluster cluster
