"""GR-ConvNet (Kumra, Joshi and Sahin, IROS 2020; arXiv 1909.04810), built from the paper.

Three convolutions down to a quarter of the input (9x9, then two 4x4 of stride 2), five
residual blocks of two 3x3 convolutions with batch norm, two 4x4 transposed convolutions back up
and a 9x9 one, 2x2 heads for quality, cos 2theta, sin 2theta (and width). With the paper's 4-channel
RGB-D input and 32 channels it has 1,900,900 parameters (the paper's 1.9 M); our input is depth
alone (1 channel): 1,893,124 with the width head.
"""
from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F


class ResidualBlock(nn.Module):
    def __init__(self, channels: int):
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1)
        self.bn1 = nn.BatchNorm2d(channels)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1)
        self.bn2 = nn.BatchNorm2d(channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.bn1(self.conv1(x)))
        return self.bn2(self.conv2(y)) + x


class GRConvNet(nn.Module):
    def __init__(self, with_width: bool = False, input_channels: int = 1, channels: int = 32):
        super().__init__()
        c = channels
        self.down = nn.Sequential(
            nn.Conv2d(input_channels, c, 9, padding=4), nn.BatchNorm2d(c), nn.ReLU(inplace=True),
            nn.Conv2d(c, 2 * c, 4, stride=2, padding=1), nn.BatchNorm2d(2 * c), nn.ReLU(inplace=True),
            nn.Conv2d(2 * c, 4 * c, 4, stride=2, padding=1), nn.BatchNorm2d(4 * c), nn.ReLU(inplace=True))
        self.residual = nn.Sequential(*(ResidualBlock(4 * c) for _ in range(5)))
        self.up = nn.Sequential(
            nn.ConvTranspose2d(4 * c, 2 * c, 4, stride=2, padding=1, output_padding=1), nn.BatchNorm2d(2 * c),
            nn.ReLU(inplace=True),
            nn.ConvTranspose2d(2 * c, c, 4, stride=2, padding=2, output_padding=1), nn.BatchNorm2d(c),
            nn.ReLU(inplace=True),
            nn.ConvTranspose2d(c, c, 9, padding=4))
        self.quality = nn.Conv2d(c, 1, 2)
        self.cos2 = nn.Conv2d(c, 1, 2)
        self.sin2 = nn.Conv2d(c, 1, 2)
        self.width = nn.Conv2d(c, 1, 2) if with_width else None
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
                nn.init.xavier_uniform_(m.weight, gain=1)

    def forward(self, depth: torch.Tensor) -> tuple[torch.Tensor, ...]:
        x = self.up(self.residual(self.down(depth)))
        out = (self.quality(x), self.cos2(x), self.sin2(x))
        return out + (self.width(x),) if self.width is not None else out
