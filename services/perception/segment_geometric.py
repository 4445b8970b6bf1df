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


def _pairs(a: np.ndarray, axis: int, k: int):
    """Views of a[p] and a[p + k] along an axis (the overlapping part)."""
    return (a[:-k], a[k:]) if axis == 0 else (a[:, :-k], a[:, k:])


def surface_normals(points: np.ndarray) -> np.ndarray:
    """Unit normals of an organised (h, w, 3) cloud from central differences; NaN where undefined."""
    du = np.full_like(points, np.nan)
    dv = np.full_like(points, np.nan)
    du[:, 1:-1] = points[:, 2:] - points[:, :-2]
    dv[1:-1] = points[2:] - points[:-2]
    n = np.cross(du, dv)
    with np.errstate(invalid="ignore", divide="ignore"):
        n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return n


class GeometricSegmenter:
    name = "geometric"

    def __init__(self, params: GeometricParams = GeometricParams()):
        self.params = params

    def cut_edges(self, frame: Frame) -> np.ndarray:
        """Pixels beside an occlusion edge or a concave fold (h, w bool)."""
        p = self.params
        pts = frame.points
        depth = frame.grid_depth
        footprint = depth / np.float32(frame.grid_camera.fx)
        normals = surface_normals(pts)
        toward_camera = np.asarray(frame.camera_position, dtype=np.float32) - pts
        normals[np.einsum("hwc,hwc->hw", normals, toward_camera) < 0] *= -1

        cut = np.zeros(depth.shape, dtype=bool)
        for axis in (0, 1):
            # k = 1 sees sharp folds and jumps; k = 2 folds that the central differences blur
            for k in (1, 2):
                d0, d1 = _pairs(depth, axis, k)
                f0, _ = _pairs(footprint, axis, k)
                p0, p1 = _pairs(pts, axis, k)
                n0, n1 = _pairs(normals, axis, k)
                delta = p1 - p0
                with np.errstate(invalid="ignore", divide="ignore"):
                    bad = (np.abs(d1 - d0) > k * p.jump_factor * f0 + p.jump_abs) | (
                        np.einsum("hwc,hwc->hw", n1 - n0, delta) / np.linalg.norm(delta, axis=-1)
                        < -p.concave_threshold)
                c0, c1 = _pairs(cut, axis, k)
                c0 |= bad
                c1 |= bad
        return cut

    def segment(self, frame: Frame, candidate: np.ndarray) -> np.ndarray:
        """Labels of the surface pieces among the candidate (above-ground) pixels."""
        cores = candidate & ~self.cut_edges(frame)
        count, labels, stats, _ = cv2.connectedComponentsWithStats(cores.astype(np.uint8), connectivity=4)
        keep = stats[:, cv2.CC_STAT_AREA] >= self.params.min_pixels
        keep[0] = False   # component 0 is the background
        remap = np.full(count, -1, dtype=np.int32)
        remap[keep] = np.arange(int(keep.sum()), dtype=np.int32)
        return remap[labels]
