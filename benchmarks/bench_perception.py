"""Perception of one 1280x720 crane camera frame (floor 150 ms).

    PYTHONPATH=. .venv/bin/python benchmarks/bench_perception.py [--repeats 20] [--learned]

Frames of Table 4.3 scenes rendered by the pybullet plant (1280x720, ZED 2i optics) are encoded
as RgbdFrame messages once; the timed part is what the service does per frame: decode, camera
pose from the slew encoder, crane-body mask, segmentation, cylinder fits, LogArray. `--learned`:
frames through the ZED 2i model, segmented by the shipped network (models/segmentation) on one
thread, perception told the camera's noise.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from crane.kinematics import CraneModel
from schemas import codec
from services.perception.camera_pose import camera_pose
from services.perception.crane_body import CraneBody
from services.perception.pipeline import make_mask_source, perceive
from services.perception.settings import Settings
from sim.eval_perception import look_at_pile, perception_settings, rgbd_message
from sim.plant.plant import Plant
from sim.plant.settings import CameraSettings, PlantSettings
from sim.scenes import table43_scene


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--configs", type=int, nargs="*", default=[1, 3, 7, 12])
    ap.add_argument("--learned", action="store_true", help="zed2i frames, the shipped learned segmenter")
    args = ap.parse_args()
    frames = []
    cameras = CameraSettings(width=1280, height=720, preset="zed2i" if args.learned else "ideal")
    with Plant(PlantSettings(), cameras) as plant:
        for config in args.configs:
            plant.reset(table43_scene(config, 0, 0), config)
            look_at_pile(plant, 0.35)
            frame = plant.render_crane_camera()
            frames.append((codec.encode(rgbd_message(frame, plant.time)).tobytes(), plant.encoder_joints()))
    settings = perception_settings("zed2i", "onnx") if args.learned else Settings()
    source = make_mask_source(settings)
    crane = CraneModel()
    body = CraneBody(crane)
    times, counts = {c: [] for c in args.configs}, {}
    for k in range(args.repeats):
        for config, (payload, joints) in zip(args.configs, frames):
            t0 = time.perf_counter()
            msg = codec.decode(payload, "loader_msgs/msg/RgbdFrame")
            position, rotation = camera_pose(crane, joints["slew"])
            logs = perceive(msg, position, rotation, source, settings, lambda p: body.inside(p, joints))
            times[config].append(time.perf_counter() - t0)
            counts[config] = len(logs.logs)
    every = np.concatenate([np.array(v) for v in times.values()]) * 1e3
    for config in args.configs:
        ms = np.array(times[config]) * 1e3
        print(f"config {config:2d} ({counts[config]} logs): median {np.median(ms):.1f} ms")
    what = "zed2i, learned segmenter" if args.learned else "ideal, geometric segmenter"
    print(f"perception of one 1280x720 frame ({what}): median {np.median(every):.1f} ms, p90 "
          f"{np.percentile(every, 90):.1f} ms over {len(every)} frames (floor 150 ms)")


if __name__ == "__main__":
    main()
