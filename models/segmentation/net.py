"""The learned log segmenter (issue 15, item 3): a small RGB-D U-Net that labels every pixel of the
crane camera frame as not-log, log, or log-contact (where one log meets another); the perception
service turns that into instances (connected log regions, cut at the contacts) and fits cylinders.

The exported ONNX graph takes the perception contract's inputs, `image` [1, 3, H, W] RGB 0..1 and
`depth` [1, 1, H, W] metres (0 = no return), H and W multiples of 8, and outputs `classes`
[1, 3, H, W], softmax probabilities.
"""
from __future__ import annotations

import torch
from torch import nn

from models.counting.unet import UNet

CLASSES = 3                   # 0 not a log, 1 log, 2 log within a few pixels of another log
WIDTHS = (12, 24, 48, 96)     # three poolings: H and W multiples of 8
DEPTH_SCALE = 0.1             # metres -> network input


class LogSegmenter(nn.Module):
    def __init__(self, widths=WIDTHS):
        super().__init__()
        self.unet = UNet(in_channels=4, classes=CLASSES, widths=widths)

    def forward(self, image: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        """Class logits (N, 3, H, W)."""
        return self.unet(torch.cat([image, depth * DEPTH_SCALE], dim=1))


class Exported(nn.Module):
    """What the ONNX file holds: softmax probabilities under the name `classes`."""

    def __init__(self, net: LogSegmenter):
        super().__init__()
        self.net = net

    def forward(self, image: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        return torch.softmax(self.net(image, depth), dim=1)


def parameters(net: nn.Module) -> int:
    return sum(p.numel() for p in net.parameters())
