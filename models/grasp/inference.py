"""Network construction, loading, and the GG-CNN-style post-processing (one pure function)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from .ggcnn import GGCNN
from .ggcnn2 import GGCNN2
from .grconvnet import GRConvNet
from .metrics import grasp_success
from .ours import GraspNet

NETWORKS = {"ours": GraspNet, "ggcnn": GGCNN, "ggcnn2": GGCNN2, "grconvnet": GRConvNet}
WEIGHTS_DIR = Path(__file__).parent / "weights"


def build_network(name: str, with_width: bool = False) -> torch.nn.Module:
    try:
        return NETWORKS[name](with_width=with_width)
    except KeyError:
        raise ValueError(f"unknown network {name!r}; choose from {sorted(NETWORKS)}") from None


def load_network(path: Path | str, channels_last: bool = False) -> torch.nn.Module:
    """A network in eval mode from a checkpoint written by models.grasp.train.

    channels_last: NHWC weights, which oneDNN runs faster on CPU (benchmarks/bench_grasp_inference.py);
    feed such a model through `maps_for` so the input matches.
    """
    state = torch.load(Path(path), map_location="cpu", weights_only=True)
    model = build_network(state["network"])
    model.load_state_dict(state["state_dict"])
    if channels_last:
        model = model.to(memory_format=torch.channels_last)
    return model.eval()


def maps_for(model: torch.nn.Module, normalised_depth: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One (H, W) normalised depth image -> the raw quality, cos 2θ and sin 2θ maps."""
    x = torch.from_numpy(np.ascontiguousarray(normalised_depth, dtype=np.float32))[None, None]
    x = x.contiguous(memory_format=torch.channels_last)   # a no-op layout for a 1-channel input
    with torch.no_grad():
        out = model(x)
    return tuple(o[0, 0].numpy() for o in out[:3])


@dataclass(frozen=True)
class ImageGrasp:
    x: float              # pixel column of the best grasp
    y: float              # pixel row
    angle: float          # radians, metrics.py convention (along the log axis), in [-pi/2, pi/2)
    quality: float        # smoothed quality at the best pixel
    quality_map: np.ndarray   # (H, W) smoothed quality
    angle_map: np.ndarray     # (H, W) angle


def post_process(quality: np.ndarray, cos2: np.ndarray, sin2: np.ndarray, sigma: float = 2.0,
                 ridge_fraction: float = 0.5) -> ImageGrasp:
    """Raw network maps -> the best image grasp (eq. 3.6), as GG-CNN post-processes them.

    The quality map and the cos/sin maps are Gaussian-smoothed (sigma 2 px, GG-CNN's value); the
    angle is 0.5 atan2(sin 2θ, cos 2θ) (eq. 2.6) of the smoothed components (smoothing the angle
    itself would average across its wrap-around); the best pixel is the quality argmax. The
    labels mark the whole graspable stretch of a log with quality 1, so the argmax can sit
    anywhere along it: the grasp then moves along the grasp's axis to the middle of the stretch
    where quality stays above `ridge_fraction` of the peak (0: keep the argmax). A friction grasp
    far off a log's centre lets the log pitch out of the tongs.
    """
    q = np.asarray(quality, np.float32).squeeze()
    c = np.asarray(cos2, np.float32).squeeze()
    s = np.asarray(sin2, np.float32).squeeze()
    if q.ndim != 2 or q.shape != c.shape or q.shape != s.shape:
        raise ValueError(f"post_process wants three equal 2-D maps, got {q.shape}, {c.shape}, {s.shape}")
    if sigma > 0:
        q, c, s = (cv2.GaussianBlur(m, (0, 0), sigma) for m in (q, c, s))
    angle = 0.5 * np.arctan2(s, c)
    row, col = np.unravel_index(int(np.argmax(q)), q.shape)
    best = float(angle[row, col])
    best = (best + math.pi / 2) % math.pi - math.pi / 2
    x, y = float(col), float(row)
    if ridge_fraction > 0:
        x, y = ridge_middle(q, x, y, best, ridge_fraction * float(q[row, col]))
    return ImageGrasp(x, y, best, float(q[row, col]), q, angle)


def ridge_middle(q: np.ndarray, x: float, y: float, angle: float, threshold: float) -> tuple[float, float]:
    """The middle of the stretch through (x, y) along `angle` (metrics.py convention) where the
    quality map stays at or above `threshold`, walking one pixel at a time to the image edge."""
    h, w = q.shape
    step = np.array([math.cos(angle), -math.sin(angle)])
    ends = []
    for sign in (1.0, -1.0):
        t = 0.0
        while True:
            u, v = np.array([x, y]) + sign * (t + 1.0) * step
            iu, iv = int(round(u)), int(round(v))
            if not (0 <= iu < w and 0 <= iv < h) or q[iv, iu] < threshold:
                break
            t += 1.0
        ends.append(sign * t)
    middle = 0.5 * (ends[0] + ends[1])
    return x + middle * step[0], y + middle * step[1]


def evaluate_predictions(outputs, truths) -> list[bool]:
    """Per image: does the post-processed best grasp match one of its ground-truth rectangles?"""
    q, c, s = (o[:, 0].detach().cpu().numpy() for o in outputs[:3])
    hits = []
    for k, rects in enumerate(truths):
        g = post_process(q[k], c[k], s[k])
        hits.append(grasp_success((g.x, g.y, g.angle, None, None), rects))
    return hits
