"""Plant real-time factor: crane + 10 logs, with and without the cameras at 5 Hz.

    python -m benchmarks.bench_plant [--seconds 20] [--width 640 --height 360]

The crane follows a slewing, luffing setpoint stream at 100 Hz (as from the CAN bridge), and the
per-step work the service does besides physics (encoder read-out, truth at 5 Hz) is included.
"With cameras" renders the crane frame and the grapple view at 5 Hz each and CDR-encodes them.
Floor (issue 3): at least 5x real time without rendering.
"""
from __future__ import annotations

import argparse
import math
import os
import statistics
import time

from crane import description as desc
from schemas import codec
from sim.plant import messages
from sim.plant.plant import Plant
from sim.plant.settings import CameraSettings, PlantSettings
from sim.scenes import random_scene


def ten_log_scene():
    for seed in range(200):
        scene = random_scene(seed, piles=(3, 3))
        if len(scene.logs) == 10:
            return scene
    raise RuntimeError("no random scene with 10 logs")


def run(plant: Plant, seconds: float, cameras: bool, encode: bool
        ) -> tuple[float, float, list[float]]:
    """Real-time factors (sim seconds per wall second, and per CPU second of this process)
    and the render times (ms)."""
    hz = plant.settings.physics_hz
    steps = int(seconds * hz)
    render_ms = []
    start, cpu_start = time.perf_counter(), time.process_time()
    for i in range(steps):
        t = plant.time
        if i % int(hz / 100) == 0:     # 100 Hz setpoints
            plant.set_joint_targets({"slew": 0.6 * math.sin(0.3 * t),
                                     "main_boom": 0.8 + 0.2 * math.sin(0.2 * t)})
        plant.step()
        plant.encoder_joints()
        plant.joint_velocities(desc.ACTUATED_JOINTS)
        if i % int(hz / 5) == 0:
            plant.logs()
            plant.grapple_truth()
            if cameras:
                r0 = time.perf_counter()
                frame = plant.render_crane_camera()
                view = plant.render_grapple_camera()
                if encode:
                    codec.encode(messages.rgbd_message(frame))
                    codec.encode(messages.segmentation_message(frame, "32SC1"))
                    if view is not None:
                        codec.encode(messages.rgbd_message(view))
                render_ms.append((time.perf_counter() - r0) * 1e3)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    return seconds / wall, seconds / cpu, render_ms


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per run")
    parser.add_argument("--width", type=int, default=CameraSettings.width)
    parser.add_argument("--height", type=int, default=CameraSettings.height)
    parser.add_argument("--renderer", default="tiny", choices=["tiny", "egl"])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    scene = ten_log_scene()
    cams = CameraSettings(width=args.width, height=args.height, renderer=args.renderer)
    with Plant(PlantSettings(), cams, scene) as plant:
        results = {}
        for label, cameras, encode in (("physics only (no rendering)", False, False),
                                       ("cameras at 5 Hz, rendered and encoded", True, True)):
            rtfs, cpu_rtfs, renders = [], [], []
            for _ in range(args.repeats):
                plant.reset(scene)
                rtf, cpu_rtf, render_ms = run(plant, args.seconds, cameras, encode)
                rtfs.append(rtf)
                cpu_rtfs.append(cpu_rtf)
                renders += render_ms
            results[label] = statistics.median(rtfs)
            extra = (f"; crane {args.width}x{args.height} + grapple 128x128 render+encode "
                     f"median {statistics.median(renders):.1f} ms per pair" if renders else "")
            print(f"{label}: real-time factor median {results[label]:.2f}x (best "
                  f"{max(rtfs):.2f}x; per CPU second {statistics.median(cpu_rtfs):.2f}x) over "
                  f"{args.repeats} x {args.seconds:.0f} s sim, 10 logs{extra}")
    floor = results["physics only (no rendering)"]
    print(f"floor >= 5x without rendering: {'MET' if floor >= 5 else 'NOT MET'} ({floor:.1f}x "
          f"wall-clock median; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")


if __name__ == "__main__":
    main()
