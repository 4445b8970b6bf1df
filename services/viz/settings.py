"""[viz] settings."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Settings:
    # tf goes out at most this often, and only for joint states newer than the last it sent (Hz).
    tf_hz: float = 10.0
    # the markers go out this often (Hz of the service clock).
    markers_hz: float = 5.0
    # a perception frame's logs are shown this long after the frame (s of the service clock); the
    # yard map's logs stay until the next map.
    frame_logs_s: float = 2.0

    def __post_init__(self):
        for name in ("tf_hz", "markers_hz", "frame_logs_s"):
            value = getattr(self, name)
            if not value > 0:
                raise ValueError(f"{name} must be positive, got {value}")
