std_msgs/Header header
Log[] logs
