"""The grasp network of the thesis, Table 2.1 (chapter 2.2.1; log version chapter 3.4).

Average-pool 300 -> 100, seven convolutions (the two 32-channel ones dilated 2 and 4, as in
GG-CNN2), one max-pool to 50x50, bilinear upsampling back to 100 and then to the input size,
1x1 heads. Kernel sizes 11, 7, then 5 reproduce Table 2.1's parameter counts (FIELD-NOTES):
78,820 with the four heads of chapter 2, 78,803 with the three heads (quality, cos 2θ, sin 2θ)
of the log version.
"""
from __future__ import annotations

import torch
from torch import nn


class GraspNet(nn.Module):
    def __init__(self, with_width: bool = False):
        super().__init__()
        self.with_width = with_width
        self.features = nn.Sequential(
            nn.AvgPool2d(kernel_size=3, stride=3),                    # (1, 100, 100)
            nn.Conv2d(1, 16, 11, padding=5),                          # 1952
            nn.Conv2d(16, 16, 7, padding=3),                          # 12560
            nn.ReLU(inplace=True),
            nn.BatchNorm2d(16),                                       # 32
            nn.MaxPool2d(2),                                          # (16, 50, 50)
            nn.Conv2d(16, 16, 5, padding=2),                          # 6416
            nn.ReLU(inplace=True),
            nn.Conv2d(16, 16, 5, padding=2),                          # 6416
            nn.BatchNorm2d(16),                                       # 32
            nn.Conv2d(16, 32, 5, padding=4, dilation=2),              # 12832
            nn.Conv2d(32, 32, 5, padding=8, dilation=4),              # 25632
            nn.ReLU(inplace=True),
            nn.BatchNorm2d(32),                                       # 64
            nn.UpsamplingBilinear2d(scale_factor=2),                  # (32, 100, 100)
            nn.Conv2d(32, 16, 5, padding=2),                          # 12816
            nn.ReLU(inplace=True),
            nn.UpsamplingBilinear2d(scale_factor=3),                  # (16, 300, 300)
        )
        self.quality = nn.Conv2d(16, 1, 1)                            # 17 each
        self.cos2 = nn.Conv2d(16, 1, 1)
        self.sin2 = nn.Conv2d(16, 1, 1)
        self.width = nn.Conv2d(16, 1, 1) if with_width else None

    def forward(self, depth: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """(B, 1, 300, 300) normalised depth -> quality, cos 2θ, sin 2θ[, width], each (B, 1, 300, 300)."""
        x = self.features(depth)
        out = (self.quality(x), self.cos2(x), self.sin2(x))
        return out + (self.width(x),) if self.width is not None else out
