"""GG-CNN (Morrison, Corke, Leitner, RSS 2018; github.com/dougsm/ggcnn, models/ggcnn.py).

Three strided convolutions and three transposed convolutions, ReLU after each, 2x2 heads.
"""
from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F


class GGCNN(nn.Module):
    def __init__(self, with_width: bool = False):
        super().__init__()
        self.with_width = with_width
        filters = [32, 16, 8, 8, 16, 32]
        self.conv1 = nn.Conv2d(1, filters[0], 9, stride=3, padding=3)
        self.conv2 = nn.Conv2d(filters[0], filters[1], 5, stride=2, padding=2)
        self.conv3 = nn.Conv2d(filters[1], filters[2], 3, stride=2, padding=1)
        self.convt1 = nn.ConvTranspose2d(filters[2], filters[3], 3, stride=2, padding=1, output_padding=1)
        self.convt2 = nn.ConvTranspose2d(filters[3], filters[4], 5, stride=2, padding=2, output_padding=1)
        self.convt3 = nn.ConvTranspose2d(filters[4], filters[5], 9, stride=3, padding=3, output_padding=1)
        self.quality = nn.Conv2d(filters[5], 1, 2)
        self.cos2 = nn.Conv2d(filters[5], 1, 2)
        self.sin2 = nn.Conv2d(filters[5], 1, 2)
        self.width = nn.Conv2d(filters[5], 1, 2) if with_width else None
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
                nn.init.xavier_uniform_(m.weight, gain=1)

    def forward(self, depth: torch.Tensor) -> tuple[torch.Tensor, ...]:
        x = F.relu(self.conv1(depth))
        x = F.relu(self.conv2(x))
        x = F.relu(self.conv3(x))
        x = F.relu(self.convt1(x))
        x = F.relu(self.convt2(x))
        x = F.relu(self.convt3(x))
        out = (self.quality(x), self.cos2(x), self.sin2(x))
        return out + (self.width(x),) if self.width is not None else out
