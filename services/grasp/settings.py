"""[grasp] settings."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Settings:
    # Checkpoint written by models.grasp.train; "" = the shipped models/grasp/weights/ours.pt.
    weights: str = ""
    # The network's input size; any other depth image is refused as malformed.
    image_size: int = 300
    # Gaussian smoothing of the quality and angle maps before the argmax (GG-CNN: 2 px).
    smoothing_sigma: float = 2.0
    # Torch CPU threads for inference, and NHWC weights (faster with oneDNN on CPU).
    threads: int = 2
    channels_last: bool = True
    # Depth at the grasp pixel: median of the valid pixels in this square window (odd, px).
    depth_window: int = 5
    # Views of one request (view_count > 1) are averaged once all arrived; a request still
    # incomplete after this long (service clock, s) is dropped with a warning.
    view_timeout_s: float = 5.0
    # Length of the grasp in the image message: the tong width (m) along the log; 0 = crane's.
    tong_width: float = 0.0

    def __post_init__(self):
        if self.image_size < 32:
            raise ValueError(f"image_size must be at least 32, got {self.image_size}")
        if self.depth_window < 1 or self.depth_window % 2 == 0:
            raise ValueError(f"depth_window must be odd and positive, got {self.depth_window}")
        if self.smoothing_sigma < 0 or self.view_timeout_s <= 0 or self.threads < 1:
            raise ValueError("need smoothing_sigma >= 0, view_timeout_s > 0 and threads >= 1")
