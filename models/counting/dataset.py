"""The grapple dataset (written by sim/grapple_dataset.py and sim/pile_grasps.py): arrays, splits,
torch datasets, and merging datasets.

One .npz per dataset: rgb (N,H,W,3) uint8, depth (N,H,W) float32 metres (NaN = no return),
labels (N,H,W) uint8 (0 background, 1 grapple, 2 grasped logs), opening_cm (N,), count (N,),
facing (N,) bool (grapple turned to face the camera), swing_rad (N,). Training the branches
also needs the U-Net's predicted classes (`predicted` (N,H,W) uint8, see train.py masks).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from .inputs import branch_input, opening_to_unit, unet_input

FIELDS = ("rgb", "depth", "labels", "opening_cm", "count", "facing", "swing_rad")


def load(path: Path) -> dict[str, np.ndarray]:
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    missing = [k for k in FIELDS if k not in arrays]
    if missing:
        raise ValueError(f"{path}: missing arrays {missing}")
    return arrays


def split(n: int, val_fraction: float = 0.1, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """90/10 train/validation indices (thesis 5.3.3), fixed by the seed."""
    order = np.random.default_rng(seed).permutation(n)
    n_val = max(1, int(round(n * val_fraction)))
    return np.sort(order[n_val:]), np.sort(order[:n_val])


class SegmentationSet(Dataset):
    """U-Net samples: input (C,H,W), labels (H,W); random mirror and colour jitter when training."""

    def __init__(self, arrays, indices, depth_only: bool = False, augment: bool = False, seed: int = 0):
        self.a, self.idx, self.depth_only, self.augment = arrays, indices, depth_only, augment
        self.rng = np.random.default_rng(seed)

    def __len__(self):
        return len(self.idx)

    def __getitem__(self, i):
        j = self.idx[i]
        rgb, depth, labels = self.a["rgb"][j], self.a["depth"][j], self.a["labels"][j]
        if self.augment:
            if self.rng.random() < 0.5:
                rgb, depth, labels = rgb[:, ::-1], depth[:, ::-1], labels[:, ::-1]
            rgb = np.clip(rgb * self.rng.uniform(0.7, 1.3) + self.rng.uniform(-20, 20), 0, 255)
        x = unet_input(None if self.depth_only else rgb, depth)
        return torch.from_numpy(x), torch.from_numpy(np.ascontiguousarray(labels, dtype=np.int64))


class BranchSet(Dataset):
    """Branch samples from masks (the U-Net's predictions): (image, distance, target)."""

    def __init__(self, arrays, indices, target: str, masks: np.ndarray, augment: bool = False, seed: int = 0):
        if target not in ("count", "opening"):
            raise ValueError(target)
        self.a, self.idx, self.target, self.masks, self.augment = arrays, indices, target, masks, augment
        self.rng = np.random.default_rng(seed)

    def __len__(self):
        return len(self.idx)

    def __getitem__(self, i):
        j = self.idx[i]
        classes = self.masks[j]
        mask = classes == 2 if self.target == "count" else classes != 0
        image, distance = branch_input(self.a["depth"][j], mask)
        if self.augment and self.rng.random() < 0.5:
            image = image[:, :, ::-1].copy()
        if self.target == "count":
            y = torch.tensor(int(self.a["count"][j]))
        else:
            y = torch.tensor(float(opening_to_unit(self.a["opening_cm"][j])))
        return torch.from_numpy(image), torch.tensor(distance, dtype=torch.float32), y


def merge(paths: list[Path], out: Path) -> dict[str, np.ndarray]:
    """One dataset of several (same fields and frame size), in the order given."""
    parts = [load(p) for p in paths]
    shapes = {p: a["rgb"].shape[1:] for p, a in zip(paths, parts)}
    if len(set(shapes.values())) > 1:
        raise ValueError(f"frame sizes differ: {shapes}")
    merged = {k: np.concatenate([a[k] for a in parts]) for k in FIELDS}
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out, **merged)
    print(f"wrote {out}: {len(merged['count'])} frames, counts {np.bincount(merged['count'], minlength=5).tolist()}")
    return merged


def main(argv=None) -> None:
    import argparse
    ap = argparse.ArgumentParser(description="merge grapple datasets: python -m models.counting.dataset A.npz B.npz --out C.npz")
    ap.add_argument("inputs", type=Path, nargs="+")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    merge(args.inputs, args.out)


if __name__ == "__main__":
    main()
