"""Every message type (ROS 2 .msg IDL, CDR-encoded) and the one table of keys."""
