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
from .metrics import grasp_success
from .ours import GraspNet

NETWORKS = {"ours": GraspNet, "ggcnn": GGCNN, "ggcnn2": GGCNN2}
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


def post_process(quality: np.ndarray, cos2: np.ndarray, sin2: np.ndarray, sigma: float = 2.0) -> ImageGrasp:
    """Raw network maps -> the best image grasp (eq. 3.6), as GG-CNN post-processes them.

    The quality map and the cos/sin maps are Gaussian-smoothed (sigma 2 px, GG-CNN's value); the
    angle is 0.5 atan2(sin 2θ, cos 2θ) (eq. 2.6) of the smoothed components (smoothing the angle
    itself would average across its wrap-around); the best pixel is the quality argmax.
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
    return ImageGrasp(float(col), float(row), best, float(q[row, col]), q, angle)


def predict_maps(model: torch.nn.Module, inputs: torch.Tensor) -> tuple[np.ndarray, ...]:
    """(B, 1, H, W) normalised depth -> numpy quality, cos, sin maps, each (B, H, W)."""
    with torch.no_grad():
        out = model(inputs)
    return tuple(o[:, 0].numpy() for o in out[:3])


def evaluate_predictions(outputs, truths) -> list[bool]:
    """Per image: does the post-processed best grasp match one of its ground-truth rectangles?"""
    q, c, s = (o[:, 0].detach().cpu().numpy() for o in outputs[:3])
    hits = []
    for k, rects in enumerate(truths):
        g = post_process(q[k], c[k], s[k])
        hits.append(grasp_success((g.x, g.y, g.angle, None, None), rects))
    return hits
