"""Procedural textures for the plant's stereo camera model: a stereo matcher needs texture, and
a real yard has it (bark along the logs, gravel on the ground). Fixed seeds: every plant process
(the physics one and its rendering mirror) writes the same images."""
from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np


def _normalised(a: np.ndarray) -> np.ndarray:
    return (a - a.min()) / max(float(a.max() - a.min()), 1e-9)


def bark(size: int = 256) -> np.ndarray:
    """RGB uint8: brown, with furrows along the texture's v (the cylinder's length)."""
    rng = np.random.default_rng(7)
    furrows = _normalised(cv2.GaussianBlur(rng.normal(size=(size, size)).astype(np.float32), (0, 0), 1.2, sigmaY=9.0))
    grain = _normalised(cv2.GaussianBlur(rng.normal(size=(size, size)).astype(np.float32), (0, 0), 0.8))
    t = 0.75 * furrows + 0.25 * grain
    return (np.stack([0.35 + 0.45 * t, 0.22 + 0.32 * t, 0.12 + 0.18 * t], -1) * 255).astype(np.uint8)


def gravel(size: int = 1024) -> np.ndarray:
    """RGB uint8: grey-brown gravel and soil at two scales."""
    rng = np.random.default_rng(8)
    fine = _normalised(cv2.GaussianBlur(rng.normal(size=(size, size)).astype(np.float32), (0, 0), 1.0))
    coarse = _normalised(cv2.GaussianBlur(rng.normal(size=(size, size)).astype(np.float32), (0, 0), 12.0))
    t = 0.6 * fine + 0.4 * coarse
    return (np.stack([0.30 + 0.30 * t, 0.29 + 0.28 * t, 0.26 + 0.24 * t], -1) * 255).astype(np.uint8)


def write(folder: Path) -> tuple[Path, Path]:
    """The bark and gravel PNGs in `folder` (written if missing), for pybullet's loadTexture."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = folder / "bark.png", folder / "gravel.png"
    for path, image in zip(paths, (bark, gravel)):
        if not path.exists():
            tmp = path.with_suffix(f".{np.random.default_rng().integers(1 << 30)}.png")
            cv2.imwrite(str(tmp), cv2.cvtColor(image(), cv2.COLOR_RGB2BGR))
            tmp.replace(path)   # atomic: two plant processes may write at once
    return paths


def sun_direction(rng: np.random.Generator) -> list[float]:
    """A light direction for the scene: any azimuth, 20-70 degrees above the horizon."""
    azimuth = rng.uniform(-math.pi, math.pi)
    elevation = math.radians(rng.uniform(20.0, 70.0))
    return [math.cos(elevation) * math.cos(azimuth), math.cos(elevation) * math.sin(azimuth), math.sin(elevation)]
