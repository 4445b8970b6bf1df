"""[counting] settings."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Settings:
    # Frame size the networks were trained on (the plant's grapple crop); other sizes are refused.
    width: int = 128
    height: int = 128
    # Weights directory (relative to the repository root or absolute) and the U-Net file in it:
    # unet_rgbd.pt (thesis) or unet_depth.pt (depth only, thesis 6.2).
    weights_dir: str = "models/counting/weights"
    unet_file: str = "unet_rgbd.pt"
    # Torch intra-op threads (the stack shares the CPU).
    threads: int = 1

    def __post_init__(self):
        if self.width % 16 or self.height % 16 or self.width <= 0 or self.height <= 0:
            raise ValueError(f"width and height must be positive multiples of 16, got {self.width}x{self.height}")
        if self.threads < 1:
            raise ValueError(f"threads must be at least 1, got {self.threads}")
