"""[counting] settings."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Settings:
    # Weights directory (relative to the repository root or absolute) and the U-Net file in it:
    # unet_rgbd.pt (thesis) or unet_depth.pt (depth only, thesis 6.2).
    weights_dir: str = "models/counting/weights"
    unet_file: str = "unet_rgbd.pt"
    # Torch intra-op threads (the stack shares the CPU).
    threads: int = 1

    def __post_init__(self):
        if self.threads < 1:
            raise ValueError(f"threads must be at least 1, got {self.threads}")
