"""Crane-camera frames with log instance labels, for the learned segmenter (issue 15, item 3).

Each sample: a random scene (half random yards of Table 4.3 piles, half single Table 4.3 layouts)
settles in the plant; the crane slews so a random log lies a random angle off the boom; the crane
camera frame is rendered through the ZED 2i model at a random noise scale (domain randomisation:
depth noise, holes, flying pixels, exposure and white balance, the scene's sun). Labels come from
the plant's segmentation truth: `instances`, the log id + 1 per pixel (0 = none); the trainer
makes its targets from them (models/segmentation/instances.py).

    nice -n 10 python -m sim.segmentation_dataset --count 800 --seed 100 --out data/segmentation/train.npz
    python -m sim.segmentation_dataset --samples --out models/segmentation/samples.npz

Seeds below 100 are left to evaluation: `sim.eval_perception` draws its scenes from seed 0, and
`--samples` writes held-out Table 4.3 scenes of seed 7 (configurations SAMPLE_CONFIGS) with what
perception is given (the frame, the slew reading) and the truth (log centres, axes, sizes), for the
shipped weights' test.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
from tqdm import tqdm

from crane.kinematics import SLEW_AXIS_X
from sim.eval_perception import look_at_pile
from sim.plant.plant import Plant
from sim.plant.settings import CameraSettings, PlantSettings
from sim.scenes import random_scene, table43_scene

NOISE_SCALE = (0.5, 2.0)
VIEW_OFFSET = (-0.3, 0.7)   # rad the aimed log lies left of the boom (the camera sits left of it)


def instances_of(ids: np.ndarray) -> np.ndarray:
    """Plant segmentation (log ids 0..999, else crane, bunk or background) -> log id + 1, 0 = none."""
    return np.where((ids >= 0) & (ids < 1000), ids + 1, 0).astype(np.uint16)


def sample_scene(rng: np.random.Generator, index: int, seed: int):
    if rng.random() < 0.5:
        return random_scene(seed * 100_000 + index)
    return table43_scene(int(rng.integers(1, 13)), int(rng.integers(0, 1000)), seed * 100_000 + index)


def generate(count: int, seed: int, width: int, height: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng([seed, 15])
    out = {"rgb": np.zeros((count, height, width, 3), np.uint8),
           "depth": np.zeros((count, height, width), np.float16),
           "instances": np.zeros((count, height, width), np.uint16),
           "noise_scale": np.zeros(count, np.float32)}
    plants: dict[float, Plant] = {}
    try:
        for i in tqdm(range(count), desc="segmentation frames"):
            scale = float(np.round(rng.uniform(*NOISE_SCALE), 1))
            if scale not in plants:
                plants[scale] = Plant(PlantSettings(seed=seed), CameraSettings(
                    width=width, height=height, preset="zed2i", noise_scale=scale))
            plant = plants[scale]
            plant.reset(sample_scene(rng, i, seed), seed * 100_000 + i)
            logs = plant.logs()
            aim = logs[int(rng.integers(len(logs)))].position
            bearing = math.atan2(aim[1], aim[0] - SLEW_AXIS_X)
            plant.move_joints({"slew": bearing - rng.uniform(*VIEW_OFFSET)}, duration_s=1.0, settle_s=0.5)
            frame = plant.render_crane_camera()
            out["rgb"][i] = frame.rgb
            out["depth"][i] = np.nan_to_num(frame.depth, nan=0.0).astype(np.float16)
            out["instances"][i], out["noise_scale"][i] = instances_of(frame.segmentation), scale
    finally:
        for plant in plants.values():
            plant.close()
    return out


SAMPLE_CONFIGS = (3, 9)   # crossed logs, a pile


def samples(width: int, height: int) -> dict[str, np.ndarray]:
    """Held-out frames with what perception is given and the truth: seed 7, zed2i at scale 1."""
    plant = Plant(PlantSettings(seed=7), CameraSettings(width=width, height=height, preset="zed2i"))
    rows = []
    try:
        for config in SAMPLE_CONFIGS:
            plant.reset(table43_scene(config, 0, 7), 7000 + config * 10)
            look_at_pile(plant, 0.35)   # as the perception evaluation looks
            rows.append((plant.render_crane_camera(), plant.encoder_joints()["slew"], plant.logs()))
    finally:
        plant.close()
    n = max(len(logs) for _, _, logs in rows)
    truth = np.full((len(rows), n, 8), np.nan, np.float32)   # centre xyz, axis xyz, length, diameter
    for i, (_, _, logs) in enumerate(rows):
        for j, log in enumerate(logs):
            truth[i, j] = [*log.position, *log.rotation[:, 0], log.length, log.diameter]
    k = rows[0][0].intrinsics
    return {"rgb": np.stack([f.rgb for f, _, _ in rows]),
            "depth": np.stack([f.depth for f, _, _ in rows]).astype(np.float16),
            "slew": np.array([slew for _, slew, _ in rows], np.float64),
            "intrinsics": np.array([k.width, k.height, k.fx, k.fy, k.cx, k.cy], np.float64),
            "truth": truth}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--count", type=int, default=600)
    parser.add_argument("--seed", type=int, default=100)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=360)
    parser.add_argument("--samples", action="store_true", help="write the held-out test samples instead")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    if args.samples:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(args.out, **samples(args.width, args.height))
        print(f"{len(SAMPLE_CONFIGS)} held-out frames -> {args.out}")
        return
    if args.seed < 100:
        parser.error(f"--seed {args.seed}: seeds below 100 are evaluation scenes (sim.eval_perception)")
    if args.count < 1:
        parser.error("--count must be at least 1")
    data = generate(args.count, args.seed, args.width, args.height)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez(args.out, **data)
    print(f"{args.count} frames -> {args.out}; log pixels {float((data['instances'] > 0).mean()):.3%}")


if __name__ == "__main__":
    main()
