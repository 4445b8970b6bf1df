"""The learned log segmenter (issue 15, item 3): a small RGB-D U-Net that gives every pixel of the
crane camera frame P(log) and a core score (how far inside its log it lies, instances.py); the
perception service turns those into instances and fits cylinders.

The exported ONNX graph takes the perception contract's inputs, `image` [1, 3, H, W] RGB 0..1 and
`depth` [1, 1, H, W] metres (0 = no return), H and W multiples of 8, and outputs `log_core`
[1, 2, H, W]: P(log) and the core score, both 0..1.
"""
from __future__ import annotations

import torch
from torch import nn

from models.counting.unet import UNet

OUTPUTS = 2                   # logits of P(log) and of the core score
WIDTHS = (12, 24, 48, 96)     # three poolings: H and W multiples of 8
DEPTH_SCALE = 0.1             # metres -> network input


class LogSegmenter(nn.Module):
    def __init__(self, widths=WIDTHS):
        super().__init__()
        self.unet = UNet(in_channels=4, classes=OUTPUTS, widths=widths)

    def forward(self, image: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        """Logits (N, 2, H, W): log, core."""
        return self.unet(torch.cat([image, depth * DEPTH_SCALE], dim=1))


class Exported(nn.Module):
    """What the ONNX file holds: P(log) and the core score under the name `log_core`."""

    def __init__(self, net: LogSegmenter):
        super().__init__()
        self.net = net

    def forward(self, image: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.net(image, depth))


def parameters(net: nn.Module) -> int:
    return sum(p.numel() for p in net.parameters())
