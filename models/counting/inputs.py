"""Turning an RGB-D grapple frame into network inputs; one implementation for training and service.

Depth is planar metres with NaN where there is no return. The U-Net sees colour in [0, 1] and
depth relative to the frame's median (the crop is centred on the grapple, so the grapple sits near
0 whatever its distance); missing depth is 0. The branches see a mask channel and the depth inside
the mask relative to the mask's median, the depth-gradient magnitude inside the mask, plus that
median distance as a scalar.
"""
from __future__ import annotations

import numpy as np

from crane.description import GRAPPLE

# The networks take square grapple frames of this many pixels (the branches' dense layer is sized
# by it); the plant renders its grapple view at this size, the counting service refuses others.
FRAME_SIZE = 128
OPENING_MIN_CM = GRAPPLE.opening_min_cm      # -72.8
OPENING_MAX_CM = GRAPPLE.opening_max_cm      # 146.2
DEPTH_SCALE_M = 1.0        # U-Net depth channel: metres from the frame median
RELIEF_SCALE_M = 0.5       # branch depth channel: metres from the mask median
DISTANCE_SCALE_M = 10.0    # branch scalar: median mask distance / this
EDGE_SCALE_M = 0.05        # branch edge channel: depth change per pixel / this, clipped at 3


def opening_to_unit(opening_cm):
    """Thesis 5.3.3: -72.8..146.2 cm mapped to [0, 1]."""
    return (np.asarray(opening_cm, dtype=np.float32) - OPENING_MIN_CM) / (OPENING_MAX_CM - OPENING_MIN_CM)


def unit_to_opening(unit):
    return OPENING_MIN_CM + np.clip(unit, 0.0, 1.0) * (OPENING_MAX_CM - OPENING_MIN_CM)


def _relative_depth(depth: np.ndarray, inside: np.ndarray, scale: float, clip: float):
    """Depth minus its median over `inside` (finite pixels), scaled and clipped; 0 elsewhere."""
    valid = inside & np.isfinite(depth)
    if not valid.any():
        return np.zeros(depth.shape, np.float32), float("nan")
    median = float(np.median(depth[valid]))
    rel = np.zeros(depth.shape, np.float32)
    rel[valid] = np.clip((depth[valid] - median) / scale, -clip, clip)
    return rel, median


def unet_input(rgb: np.ndarray | None, depth: np.ndarray) -> np.ndarray:
    """(C, H, W) float32: RGB-D (4 channels) or depth only (1 channel) when rgb is None."""
    rel, _ = _relative_depth(depth, np.ones(depth.shape, bool), DEPTH_SCALE_M, 3.0)
    if rgb is None:
        return rel[None]
    colour = np.moveaxis(np.asarray(rgb, np.float32) / 255.0, -1, 0)
    return np.concatenate([colour, rel[None]], axis=0)


def branch_input(depth: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, float]:
    """Masked depth for a branch: ((3, H, W) mask, relief, edges; normalised median distance).

    An empty mask (no logs seen) gives zeros and distance 0: the counting branch must read that
    as 0 logs.
    """
    mask = mask & np.isfinite(depth)
    relief, median = _relative_depth(depth, mask, RELIEF_SCALE_M, 2.0)
    distance = 0.0 if not np.isfinite(median) else median / DISTANCE_SCALE_M
    # Gradient of the masked depth (missing pixels as the median): steps between touching logs
    # and between tongs and logs; the mask's own border is left out.
    filled = np.where(mask, depth, median if np.isfinite(median) else 0.0).astype(np.float32)
    gy, gx = np.gradient(filled)
    edges = np.where(mask, np.clip(np.hypot(gx, gy) / EDGE_SCALE_M, 0.0, 3.0), 0.0).astype(np.float32)
    return np.stack([mask.astype(np.float32), relief, edges]), distance
