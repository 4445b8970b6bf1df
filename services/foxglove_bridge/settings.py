"""[foxglove_bridge] settings."""
from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Settings:
    # The WebSocket server for the Foxglove app; loopback only unless set otherwise (0 = any free
    # port, reported in the log and the health detail).
    host: str = "127.0.0.1"
    port: int = 8765
    # Key-expression filters over the recorded keys of the key table: those become channels.
    keys: list[str] = field(default_factory=lambda: ["loader/**"])
    # Messages buffered per client before the oldest is dropped (a slow viewer never slows us).
    backlog: int = 64

    def __post_init__(self):
        if not 0 <= self.port <= 65535:
            raise ValueError(f"port must be within 0..65535, got {self.port}")
        if self.backlog <= 0:
            raise ValueError(f"backlog must be positive, got {self.backlog}")
