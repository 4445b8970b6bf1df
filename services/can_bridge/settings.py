"""[can_bridge] settings; the defaults are the documented values."""
from __future__ import annotations

from dataclasses import dataclass, field

from canbus import CanBusSettings


@dataclass(frozen=True)
class Settings:
    # The CAN bus ([can_bridge.bus]); the plant's simulated devices open the same one.
    bus: CanBusSettings = field(default_factory=CanBusSettings)
    # Network map (nodes, PDOs, scaling); "" is schemas/canopen/network.toml.
    network_map: str = ""
    # Control cycle: one RPDO set to the PLC and one joint_states message per cycle, Hz.
    control_rate_hz: float = 100.0
    # A setpoint older than this (service clock) makes the bridge hold; the thesis-test-bed 200 ms.
    setpoint_timeout_s: float = 0.2
    # Largest distance (rad or m) from the commanded position a new setpoint may ask for; above it
    # the bridge holds (setpoint_jump). Keep it above the trajectory service's RESYNC_DEVIATION
    # (0.25), or a stream held that far from the crane could never resume.
    max_setpoint_jump: float = 0.3
    # Encoder cyclic TPDO period written to 6200h at start-up, ms.
    encoder_cycle_ms: int = 10
    # Heartbeat producer time written to 1017h of every node, ms.
    heartbeat_ms: int = 100
    # A node silent for longer than this (wall time; the bus runs in wall time) is lost, s.
    heartbeat_timeout_s: float = 0.35
    # An OPERATIONAL encoder whose position PDO is older than this is lost, s.
    feedback_timeout_s: float = 0.1
    # A cycle that starts later than this fraction of a period after its slot counts as late.
    late_fraction: float = 0.5
    # SCHED_FIFO priority of the bridge's threads (1-99; 0 = normal scheduling). Needs CAP_SYS_NICE;
    # without it the bridge logs a warning and runs at normal priority.
    realtime_priority: int = 0

    def __post_init__(self):
        for name in ("control_rate_hz", "setpoint_timeout_s", "max_setpoint_jump", "encoder_cycle_ms",
                     "heartbeat_ms", "heartbeat_timeout_s", "feedback_timeout_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if not 0 < self.late_fraction <= 1:
            raise ValueError(f"late_fraction must be in (0, 1], got {self.late_fraction}")
        if not 0 <= self.realtime_priority <= 98:   # the control thread runs one above it
            raise ValueError(f"realtime_priority must be 0 (normal scheduling) or 1..98, got {self.realtime_priority}")
        if self.heartbeat_timeout_s * 1000 <= self.heartbeat_ms:
            raise ValueError(f"heartbeat_timeout_s ({self.heartbeat_timeout_s} s) must be longer than the "
                             f"heartbeat period heartbeat_ms ({self.heartbeat_ms} ms)")
