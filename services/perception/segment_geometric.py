"""The built-in, training-free log segmenter: depth geometry only.

1. Ground removal: points higher than `min_height` above the ground (known plane z = 0 in the base
   frame, or a RANSAC plane) and lower than `max_height` are log candidates.
2. Surface grouping: neighbouring pixels belong to one surface unless the depth jumps between them
   (an occlusion edge) or the surface folds concavely between them. A log's surface is convex
   everywhere; where two logs touch, lie side by side, or one crosses over another, the surface
   between them is a concave crease or an occlusion edge, so cutting there splits touching and
   crossed logs. Connected components of what is left are surface pieces.
3. A log whose middle is hidden by a crossing log falls apart in two pieces; those are joined
   again after the cylinder fit (logs.py: merge_fragments), whatever the mask source.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .cloud import Frame


@dataclass(frozen=True)
class GeometricParams:
    # depth jump between neighbours that cuts: jump_factor pixel footprints plus jump_abs metres
    jump_factor: float = 4.0
    jump_abs: float = 0.02
    # (n_q - n_p) . (q - p) / |q - p| below -concave_threshold cuts (a fold of roughly 10 degrees)
    concave_threshold: float = 0.15
    min_pixels: int = 30


def _unit(v: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / np.sqrt(np.einsum("ij,ij->i", v, v))[:, None]


class GeometricSegmenter:
    name = "geometric"
    learned = False

    def __init__(self, params: GeometricParams = GeometricParams()):
        self.params = params

    def cut_edges(self, frame: Frame, candidate: np.ndarray) -> np.ndarray:
        """Candidate pixels beside an occlusion edge or a concave fold with another candidate.

        Only candidate pixels are visited (the ground is most of the image)."""
        p = self.params
        h, w = candidate.shape
        flat = candidate.ravel()
        idx = np.flatnonzero(flat)
        cut = np.zeros(h * w, dtype=bool)
        if len(idx) == 0:
            return cut.reshape(h, w)
        points = frame.points.reshape(-1, 3)
        depth = frame.grid_depth.ravel()
        rows, cols = np.divmod(idx, w)
        # normals from central differences (NaN at the border or next to a pixel without return)
        inner = (cols > 0) & (cols < w - 1) & (rows > 0) & (rows < h - 1)
        safe = np.where(inner, idx, w + 1 if h > 2 and w > 2 else 0)
        du = points[safe + 1] - points[safe - 1]
        dv = points[safe + w] - points[safe - w]
        normals = np.full((h * w, 3), np.nan, dtype=np.float32)
        n = _unit(np.cross(du, dv))
        n[~inner] = np.nan
        toward_camera = np.asarray(frame.camera_position, dtype=np.float32) - points[idx]
        n[np.einsum("ij,ij->i", n, toward_camera) < 0] *= -1
        normals[idx] = n
        footprint = depth[idx] / np.float32(frame.grid_camera.fx)
        # k = 1 sees sharp folds and jumps; k = 2 folds that the central differences blur
        for offset, k, fits in ((1, 1, cols + 1 < w), (2, 2, cols + 2 < w),
                                (w, 1, rows + 1 < h), (2 * w, 2, rows + 2 < h)):
            sel = np.flatnonzero(fits)
            sel = sel[flat[idx[sel] + offset]]
            a = idx[sel]
            b = a + offset
            delta = points[b] - points[a]
            with np.errstate(invalid="ignore", divide="ignore"):
                jump = np.abs(depth[b] - depth[a]) > k * p.jump_factor * footprint[sel] + p.jump_abs
                fold = (np.einsum("ij,ij->i", normals[b] - normals[a], delta)
                        / np.sqrt(np.einsum("ij,ij->i", delta, delta))) < -p.concave_threshold
            # Cut one pixel per bad pair, so a cut line is one pixel wide and a log only a few
            # pixels across survives: the farther pixel of a jump (the hidden surface), the
            # middle pixel of a two-pixel fold, the farther pixel of a one-pixel fold.
            far = np.where(depth[b] > depth[a], b, a)
            cut[far[jump]] = True
            fold &= ~jump
            cut[(a + offset // 2)[fold] if k == 2 else far[fold]] = True
        return cut.reshape(h, w)

    def segment(self, frame: Frame, candidate: np.ndarray) -> np.ndarray:
        """Labels of the surface pieces among the candidate (above-ground) pixels."""
        cores = candidate & ~self.cut_edges(frame, candidate)
        count, labels, stats, _ = cv2.connectedComponentsWithStats(cores.astype(np.uint8), connectivity=4)
        keep = stats[:, cv2.CC_STAT_AREA] >= self.params.min_pixels
        keep[0] = False   # component 0 is the background
        remap = np.full(count, -1, dtype=np.int32)
        remap[keep] = np.arange(int(keep.sum()), dtype=np.int32)
        return remap[labels]
