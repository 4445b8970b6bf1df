"""Generate the synthetic log-grasping dataset into one folder of .npy files.

    PYTHONPATH=. .venv/bin/python -m models.grasp.generate --out data/grasp_logs --count 3000 --seed 0

Writes depth.npy (N, 300, 300) float16 metres with NaN holes, rects.npy (N, 16, 5) float32
image rectangles (NaN padded; models/grasp/metrics.py convention), meta.npz (scene kind,
camera height and yaw per image) and info.json (the command's arguments).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from cameras import d435_depth

from .dataset import MAX_RECTS, SCENE_KINDS, make_sample, pad_rects


def generate(out: Path, count: int, seed: int, size: int = 300, clean_fraction: float = 0.3) -> None:
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    camera = d435_depth(size, size)
    depth = np.lib.format.open_memmap(out / "depth.npy", mode="w+", dtype=np.float16, shape=(count, size, size))
    rects = np.full((count, MAX_RECTS, 5), np.nan, np.float32)
    kinds = np.zeros(count, np.int8)
    heights = np.zeros(count, np.float32)
    yaws = np.zeros(count, np.float32)
    for i in tqdm(range(count), desc="scenes", unit="img"):
        # the rendering service sends clean depth; the noisy rest keeps the network robust
        s = make_sample(rng, camera, noise=rng.random() >= clean_fraction)
        depth[i] = s.depth
        rects[i] = pad_rects(s.rects)
        kinds[i], heights[i], yaws[i] = SCENE_KINDS.index(s.kind), s.camera_height, s.camera_yaw
    depth.flush()
    np.save(out / "rects.npy", rects)
    np.savez(out / "meta.npz", kinds=kinds, heights=heights, yaws=yaws, kind_names=np.array(SCENE_KINDS))
    (out / "info.json").write_text(json.dumps({"count": count, "seed": seed, "size": size, "clean_fraction": clean_fraction,
                                               "camera": "d435_depth", "fx": camera.fx}, indent=1))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description="generate the synthetic log-grasping dataset")
    ap.add_argument("--out", type=Path, default=Path("data/grasp_logs"))
    ap.add_argument("--count", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--size", type=int, default=300)
    ap.add_argument("--clean-fraction", type=float, default=0.3,
                    help="share of images without D435 noise and holes (1: all ideal, as the rendering service sends)")
    args = ap.parse_args(argv)
    generate(args.out, args.count, args.seed, args.size, clean_fraction=args.clean_fraction)


if __name__ == "__main__":
    main()
