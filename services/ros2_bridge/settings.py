"""[ros2_bridge] settings."""
from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Settings:
    # ROS_DOMAIN_ID of the ROS 2 side (rmw_zenoh keeps domains apart by this key prefix).
    domain_id: int = 0
    # The bridge's ROS 2 node: its name and namespace as `ros2 node list` shows them.
    node: str = "loader_bridge"
    namespace: str = ""
    # Key-expression filters over the recorded keys of the key table: those become ROS 2 topics
    # (/loader/...), with the keys' own message types.
    keys: list[str] = field(default_factory=lambda: ["loader/**"])
    # Topics taken back from ROS 2 onto our keys: key names of the table that name ros2_bridge a
    # publisher (cycle control and the e-stop).
    inbound: list[str] = field(default_factory=lambda: ["cycle_control", "estop"])
    # KEEP_LAST depth announced in the endpoints' QoS.
    depth: int = 10

    def __post_init__(self):
        if not 0 <= self.domain_id <= 232:
            raise ValueError(f"domain_id must be within 0..232 (ROS_DOMAIN_ID), got {self.domain_id}")
        if not self.node or "/" in self.node:
            raise ValueError(f"node must be a plain ROS 2 node name, got {self.node!r}")
        if self.namespace and not self.namespace.startswith("/"):
            raise ValueError(f"namespace must be empty or start with '/', got {self.namespace!r}")
        if self.depth <= 0:
            raise ValueError(f"depth must be positive, got {self.depth}")
