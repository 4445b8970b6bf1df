"""[recorder] settings."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal


@dataclass(frozen=True)
class Settings:
    # Where recordings go (relative to the working directory); one sub-directory per run is not
    # made: files are named <prefix>_<UTC start>_<index>.mcap.
    directory: str = "data/recordings"
    prefix: str = "loader"
    # A new file is started once the current one passes this size, MiB.
    rotate_mib: float = 1024.0
    # zstd level 1 keeps up with 15 Hz RGB-D frames on one core (benchmarks/bench_recorder.py).
    compression: Literal["zstd", "lz4", "none"] = "zstd"
    compression_level: int = 1
    # A chunk is written when it holds this much, or when its first message is this old; a kill -9
    # loses at most the chunk in progress.
    chunk_kib: int = 4096
    chunk_max_age_s: float = 1.0
    # Payload bytes allowed to wait for the writer; beyond this, messages are dropped and counted.
    queue_mib: float = 1024.0
    # Key-expression filters over the recorded keys of the key table.
    keys: list[str] = field(default_factory=lambda: ["loader/**"])

    def __post_init__(self):
        for name in ("rotate_mib", "chunk_max_age_s", "queue_mib"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.chunk_kib <= 0:
            raise ValueError(f"chunk_kib must be positive, got {self.chunk_kib}")
