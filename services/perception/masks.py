"""Instance masks of logs: one interface, two sources (depth geometry, or an ONNX model).

A mask source turns a Frame (and the pixels above the ground) into a label image on the frame's processing grid: int32, one value
per log instance (0, 1, ...), -1 where there is no log. Every later step (cylinder fit, merging
the pieces of an occluded log, confidence) is the same whatever made the masks.
"""
from __future__ import annotations

from typing import Protocol

import cv2
import numpy as np

from .cloud import Frame


class MaskSource(Protocol):
    name: str
    # a learned source finds logs from their look: it is given every return in range, and its
    # logs are refined from their masks' rays (logs.detect_logs)
    learned: bool

    def segment(self, frame: Frame, candidate: np.ndarray) -> np.ndarray:
        """(h, w) int32 labels on frame's grid; NOT_LOG, or UNASSIGNED_LOG for a log pixel of no one
        instance (both defined in models.segmentation.instances).

        candidate: (h, w) bool, the pixels with a return above the ground (where logs can be).
        """


def height_above_ground(frame: Frame, ground: str = "known", *, seed: int = 0) -> np.ndarray:
    """Height of every grid point above the ground: the known plane z = 0, or a RANSAC plane fit.

    "ransac" is for a real yard whose ground is not exactly the base frame's z = 0: the plane with
    the most support within 30 degrees of level.
    """
    z = frame.points[..., 2]
    if ground == "known":
        return z
    if ground != "ransac":
        raise ValueError(f"ground must be 'known' or 'ransac', got {ground!r}")
    pts = frame.points[frame.valid]
    if len(pts) < 100:
        return z
    rng = np.random.default_rng(seed)
    sample = pts[rng.choice(len(pts), min(len(pts), 4000), replace=False)]
    best, best_count = None, -1
    for _ in range(200):
        a, b, c = sample[rng.choice(len(sample), 3, replace=False)]
        n = np.cross(b - a, c - a)
        norm = np.linalg.norm(n)
        if norm < 1e-9:
            continue
        n = n / norm
        if n[2] < 0:
            n = -n
        if n[2] < np.cos(np.radians(30)):
            continue
        d = (sample - a) @ n
        count = int((np.abs(d) < 0.03).sum())
        if count > best_count:
            best, best_count = (n, float(a @ n)), count
    if best is None:
        return z
    n, offset = best
    return frame.points @ n.astype(np.float32) - np.float32(offset)


def label_image_from_masks(masks: np.ndarray, scores: np.ndarray, shape: tuple[int, int],
                           score_threshold: float, mask_threshold: float = 0.5) -> np.ndarray:
    """(N, H', W') instance probabilities -> (h, w) labels; overlaps go to the higher score."""
    labels = np.full(shape, -1, dtype=np.int32)
    best = np.full(shape, -np.inf, dtype=np.float32)
    keep = [i for i in np.argsort(-scores) if scores[i] >= score_threshold]
    for label, i in enumerate(keep):
        m = masks[i].astype(np.float32)
        if m.shape != shape:
            m = cv2.resize(m, (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)
        on = (m >= mask_threshold) & (scores[i] > best)
        labels[on] = label
        best[on] = scores[i]
    return labels
