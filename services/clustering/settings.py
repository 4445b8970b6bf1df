"""[clustering] settings."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class Settings:
    # Complete-linkage cut (3.2): logs in one pile are all less than this far apart, metres.
    distance_threshold: float = 2.0
    # What is clustered: the coordinator's yard map (logs fused over views, those left in the
    # yard taken out) or each perception frame's logs.
    source: Literal["yard_map", "logs"] = "logs"
    # Logs reported with less confidence than this are left out of the piles.
    min_confidence: float = 0.0

    def __post_init__(self):
        if not self.distance_threshold > 0:
            raise ValueError(f"distance_threshold must be positive, got {self.distance_threshold}")
        if not 0.0 <= self.min_confidence <= 1.0:
            raise ValueError(f"min_confidence must be within 0..1, got {self.min_confidence}")
