"""Datasets on disk: the generated log dataset (.npy) and the Cornell grasping dataset format."""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .dataset import MAX_RECTS, pad_rects

CORNELL_SHAPE = (480, 640)


@dataclass
class GraspData:
    depth: np.ndarray    # (N, H, W) planar depth in metres (float16/32, NaN holes); may be a memmap
    rects: np.ndarray    # (N, MAX_RECTS, 5) rectangles, NaN padded (metrics.py convention)

    def __len__(self) -> int:
        return len(self.depth)


class DatasetError(ValueError):
    """A dataset folder that cannot be trained on as it is; the message says what and where."""


def load_data(path: Path, cornell: bool = False, size: int = 300) -> GraspData:
    """A dataset folder; its images must all be size x size (the networks' input) and every image
    must have its rectangles, else DatasetError."""
    path = Path(path)
    if cornell:
        return load_cornell(path, size)
    if not (path / "depth.npy").exists():
        raise FileNotFoundError(f"{path} has no depth.npy: generate it with `python -m models.grasp.generate --out {path}`")
    depth, rects = np.load(path / "depth.npy", mmap_mode="r"), np.load(path / "rects.npy")
    if depth.ndim != 3 or depth.shape[1:] != (size, size):
        raise DatasetError(f"{path / 'depth.npy'}: images of {'x'.join(map(str, depth.shape[1:]))} pixels "
                           f"(array {depth.shape}); the networks take {size}x{size}: regenerate with --size {size}")
    if rects.ndim != 3 or rects.shape[0] != depth.shape[0] or rects.shape[2] != 5:
        raise DatasetError(f"{path / 'rects.npy'}: shape {rects.shape} does not match {depth.shape[0]} images "
                           f"of (up to {MAX_RECTS}) 5-value rectangles")
    return GraspData(depth, rects)


def split_indices(n: int, seed: int = 0, test_fraction: float = 0.1, fold: int | None = None,
                  folds: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """(train, test) indices: a seeded shuffle, then the last `test_fraction`, or fold `fold` of `folds`."""
    order = np.random.default_rng(seed).permutation(n)
    if fold is None:
        n_test = max(1, int(round(n * test_fraction)))
        return np.sort(order[:-n_test]), np.sort(order[-n_test:])
    chunks = np.array_split(order, folds)
    test = chunks[fold]
    train = np.concatenate([c for k, c in enumerate(chunks) if k != fold])
    return np.sort(train), np.sort(test)


# --- Cornell ----------------------------------------------------------------------------------------

def read_cornell_rectangles(path: Path) -> np.ndarray:
    """pcdXXXXcpos.txt: four 'x y' lines per rectangle (corners in order; the first edge runs
    along the gripper's closing direction, the second along its jaws). Rectangles with NaN
    corners are skipped. Returns (K, 5) in the metrics.py convention: angle and length along the
    jaws (what closes across the object), width = the gripper opening."""
    lines = [ln.split() for ln in Path(path).read_text().splitlines() if ln.strip()]
    rects = []
    for k in range(0, len(lines) - 3, 4):
        try:
            pts = np.array([[float(v) for v in ln[:2]] for ln in lines[k:k + 4]])
        except ValueError:
            continue
        if not np.all(np.isfinite(pts)):
            continue
        centre = pts.mean(axis=0)
        opening = pts[1] - pts[0]
        jaw = pts[2] - pts[1]
        angle = math.atan2(-jaw[1], jaw[0])
        angle = (angle + math.pi / 2) % math.pi - math.pi / 2
        rects.append((centre[0], centre[1], angle, float(np.linalg.norm(jaw)), float(np.linalg.norm(opening))))
    return np.array(rects, dtype=np.float32).reshape(-1, 5)


def read_cornell_depth(stem: Path) -> np.ndarray:
    """Depth in metres (NaN where missing) from pcdXXXXd.tiff if present, else the pcdXXXX.txt point cloud
    (PCD ASCII: x y z rgb index, millimetres; depth = range of the point, as GG-CNN computes it)."""
    tiff = stem.with_name(stem.name + "d.tiff")
    if tiff.exists():
        depth = cv2.imread(str(tiff), cv2.IMREAD_UNCHANGED).astype(np.float32)
    else:
        depth = np.zeros(CORNELL_SHAPE, np.float32)
        for line in stem.with_suffix(".txt").read_text().splitlines():
            parts = line.split()
            if len(parts) != 5 or not re.match(r"^-?[\d.]", parts[0]):
                continue
            x, y, z = (float(v) for v in parts[:3])
            index = int(float(parts[4]))
            depth[index // CORNELL_SHAPE[1], index % CORNELL_SHAPE[1]] = math.sqrt(x * x + y * y + z * z) / 1000.0
    depth[~(depth > 0)] = np.nan
    return depth


def load_cornell(root: Path, size: int = 300) -> GraspData:
    """Every pcdXXXXcpos.txt under root with its depth, cropped size x size around the grasps (GG-CNN)."""
    depths, rects = [], []
    for cpos in sorted(Path(root).rglob("pcd*cpos.txt")):
        stem = cpos.with_name(cpos.name[: -len("cpos.txt")])
        r = read_cornell_rectangles(cpos)
        if not len(r):
            continue
        depth = read_cornell_depth(stem)
        h, w = depth.shape
        cx, cy = r[:, 0].mean(), r[:, 1].mean()
        left = int(max(0, min(round(cx) - size // 2, w - size)))
        top = int(max(0, min(round(cy) - size // 2, h - size)))
        depths.append(depth[top:top + size, left:left + size])
        r = r.copy()
        r[:, 0] -= left
        r[:, 1] -= top
        rects.append(pad_rects(r, MAX_RECTS))
    if not depths:
        raise FileNotFoundError(f"no pcd*cpos.txt files under {root}")
    return GraspData(np.stack(depths), np.stack(rects))
