"""U-Net for grapple segmentation (thesis 5.1-5.2, Figure 5.3), sized for a CPU.

Changes from the original U-Net, as in the thesis: RGB-D input (4 channels; 1 for the depth-only
variant of 6.2), zero padding so the output keeps the input size, batch normalisation after every
convolution. Classes: 0 background, 1 grapple, 2 grasped logs. Four down/up steps; the channel
widths are a fraction of the original 64..1024 so a 128x128 frame runs in a few ms on two cores.
"""
from __future__ import annotations

import torch
from torch import nn

CLASSES = 3
WIDTHS = (8, 16, 32, 64, 128)   # per level, the last is the bottleneck


def double_conv(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, padding=1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True),
        nn.Conv2d(c_out, c_out, 3, padding=1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True),
    )


class UNet(nn.Module):
    def __init__(self, in_channels: int = 4, classes: int = CLASSES, widths=WIDTHS):
        super().__init__()
        self.in_channels = in_channels
        self.down = nn.ModuleList()
        c = in_channels
        for w in widths[:-1]:
            self.down.append(double_conv(c, w))
            c = w
        self.bottom = double_conv(widths[-2], widths[-1])
        self.up = nn.ModuleList()
        self.up_conv = nn.ModuleList()
        for w_skip, w_below in zip(reversed(widths[:-1]), reversed(widths[1:])):
            self.up.append(nn.Sequential(nn.ConvTranspose2d(w_below, w_skip, 2, stride=2, bias=False),
                                         nn.BatchNorm2d(w_skip), nn.ReLU(inplace=True)))
            self.up_conv.append(double_conv(2 * w_skip, w_skip))
        self.head = nn.Conv2d(widths[0], classes, 1)
        self.pool = nn.MaxPool2d(2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, C, H, W) with H, W multiples of 16 -> class logits (N, classes, H, W)."""
        skips = []
        for block in self.down:
            x = block(x)
            skips.append(x)
            x = self.pool(x)
        x = self.bottom(x)
        for up, conv, skip in zip(self.up, self.up_conv, reversed(skips)):
            x = conv(torch.cat([up(x), skip], dim=1))
        return self.head(x)
