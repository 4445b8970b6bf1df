"""The counting and opening branches (thesis 5.2, Figures 5.4 and 5.5): one CNN, two heads.

Both take a masked depth image (the counting branch: the grasped-log mask; the opening branch:
grapple and logs) and differ only in the last dense layer: class logits (0..3 logs and 4 or more;
the thesis has 0..3) or one
opening value in [0, 1] (-72.8..146.2 cm). Input channels (see models.counting.inputs): the mask
itself, the depth inside it relative to its median (relief) and the depth-gradient magnitude
inside it (where one log's surface meets the next); the median distance to the camera goes to the
dense layers, because the crop's scale in pixels per metre depends on it. The last feature map
(4x4 for a 128x128 frame) is flattened, not pooled: where the tong tips are is the opening.
"""
from __future__ import annotations

import torch
from torch import nn

# 0..3 logs as the thesis, and 4 meaning "4 or more": staged in the plant, bundles of 5 and 6 thin
# logs stayed in the tongs 0 and 1 times in 15 (4 of them: 4 in 15); the yard's grasps took at most 4.
COUNT_CLASSES = 5
BRANCH_CHANNELS = 3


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
        self.features = nn.Sequential(*layers, nn.AdaptiveAvgPool2d(4), nn.Flatten())
        self.dense = nn.Sequential(nn.Linear(16 * c + 1, 128), nn.ReLU(inplace=True), nn.Dropout(0.2),
                                   nn.Linear(128, outputs))
        self.outputs = outputs

    def forward(self, image: torch.Tensor, distance: torch.Tensor) -> torch.Tensor:
        """image (N, 3, H, W), distance (N,) in normalised units -> (N, outputs) raw outputs."""
        return self.dense(torch.cat([self.features(image), distance[:, None]], dim=1))


def counting_branch(classes: int = COUNT_CLASSES) -> Branch:
    return Branch(classes)


def opening_branch() -> Branch:
    return Branch(1)
