"""The counting and opening branches (thesis 5.2, Figures 5.4 and 5.5): one CNN, two heads.

Both take a masked depth image (the counting branch: the grasped-log mask; the opening branch:
grapple and logs) and differ only in the last dense layer: 4 class logits (0..3 logs) or one
opening value in [0, 1] (-72.8..146.2 cm). Input channels (see models.counting.inputs): the mask
itself and the depth inside it relative to its median, so the branch sees shape and relief; the
median distance to the camera goes to the dense layers, because the crop's scale in pixels per
metre depends on it.
"""
from __future__ import annotations

import torch
from torch import nn

COUNT_CLASSES = 4
BRANCH_CHANNELS = 2


def conv_block(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, padding=1, bias=False), nn.BatchNorm2d(c_out),
                         nn.ReLU(inplace=True), nn.MaxPool2d(2))


class Branch(nn.Module):
    def __init__(self, outputs: int, in_channels: int = BRANCH_CHANNELS, widths=(16, 32, 64, 64, 64)):
        super().__init__()
        layers, c = [], in_channels
        for w in widths:
            layers.append(conv_block(c, w))
            c = w
        self.features = nn.Sequential(*layers, nn.AdaptiveAvgPool2d(2), nn.Flatten())
        self.dense = nn.Sequential(nn.Linear(4 * c + 1, 64), nn.ReLU(inplace=True), nn.Dropout(0.2),
                                   nn.Linear(64, outputs))
        self.outputs = outputs

    def forward(self, image: torch.Tensor, distance: torch.Tensor) -> torch.Tensor:
        """image (N, 2, H, W), distance (N,) in normalised units -> (N, outputs) raw outputs."""
        return self.dense(torch.cat([self.features(image), distance[:, None]], dim=1))


def counting_branch() -> Branch:
    return Branch(COUNT_CLASSES)


def opening_branch() -> Branch:
    return Branch(1)
