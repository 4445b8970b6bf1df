"""GG-CNN2 (Morrison, Corke, Leitner, IJRR 2020; github.com/dougsm/ggcnn, models/ggcnn2.py).

Four convolutions with two max-pools, two dilated convolutions (2 and 4), two bilinear
upsamplings each followed by a 3x3 convolution, 1x1 heads.
"""
from __future__ import annotations

import torch
from torch import nn


class GGCNN2(nn.Module):
    def __init__(self, with_width: bool = False):
        super().__init__()
        self.with_width = with_width
        f = [16, 16, 32, 16]
        self.features = nn.Sequential(
            nn.Conv2d(1, f[0], 11, padding=5),
            nn.ReLU(inplace=True),
            nn.Conv2d(f[0], f[0], 5, padding=2),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(2),
            nn.Conv2d(f[0], f[1], 5, padding=2),
            nn.ReLU(inplace=True),
            nn.Conv2d(f[1], f[1], 5, padding=2),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(2),
            nn.Conv2d(f[1], f[2], 5, dilation=2, padding=4),
            nn.ReLU(inplace=True),
            nn.Conv2d(f[2], f[2], 5, dilation=4, padding=8),
            nn.ReLU(inplace=True),
            nn.UpsamplingBilinear2d(scale_factor=2),
            nn.Conv2d(f[2], f[3], 3, padding=1),
            nn.ReLU(inplace=True),
            nn.UpsamplingBilinear2d(scale_factor=2),
            nn.Conv2d(f[3], f[3], 3, padding=1),
            nn.ReLU(inplace=True),
        )
        self.quality = nn.Conv2d(f[3], 1, 1)
        self.cos2 = nn.Conv2d(f[3], 1, 1)
        self.sin2 = nn.Conv2d(f[3], 1, 1)
        self.width = nn.Conv2d(f[3], 1, 1) if with_width else None
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
                nn.init.xavier_uniform_(m.weight, gain=1)

    def forward(self, depth: torch.Tensor) -> tuple[torch.Tensor, ...]:
        x = self.features(depth)
        out = (self.quality(x), self.cos2(x), self.sin2(x))
        return out + (self.width(x),) if self.width is not None else out
