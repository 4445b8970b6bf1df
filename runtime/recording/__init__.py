"""MCAP recordings: writing (recorder service), reading, recovery, replay and process replay."""
from .mcapfile import McapWriter, RotatingWriter, header_stamp_ns, key_expr, ros_topic, stamp_first
from .reading import Recorded, Recovery, matches, read, recording_files, recover
from .replay import ReplayStats, replay

__all__ = ["McapWriter", "RotatingWriter", "header_stamp_ns", "key_expr", "ros_topic", "stamp_first",
           "Recorded", "Recovery", "matches", "read", "recording_files", "recover", "ReplayStats", "replay"]
