"""Probe: fill the bunk in-process (plant, planner, executor, no stack) with loads from the ground,
as the yard's cycle takes them (grasp, face the camera, unload at the coordinator's drop point,
release), and count what stays in the bunk.

    python -m sim.probe_bunk_fill [--loads 8] [--seed 1] [--pairs] [--clearance 0.35] [--holds 0]
                                  [--off-centre 0] [--max-length 4]

--pairs: each load is two parallel logs side by side, grasped between them. --holds S: short
CAN-bridge holds about every S s of sim time (sim.probe_grasp_holds). --clearance: how far the
lowest held log is above the load when the tongs open (the coordinator's bunk_drop_clearance_m).
--off-centre M: each log is grasped up to M m (uniform, either way) off its middle and dropped
by the grasp centre, as a log that slid in the tongs on the way (M 0.9, seed 1: 8 of 10 stayed).
Single logs stayed 40 of 40 at 0.85 m (4 seeds); pairs lost one log in 16 at 0.85 m (4 seeds) and
none of 47 at 0.35 m (3 seeds); with holds every ~8 s, single loads stayed 1 of 10, and 10 of 10
with the plant's grapple keeping its clamp through a hold (cb819b7, reverted until the counting
network is retrained with it).
"""
from __future__ import annotations

import argparse
import math
import random

import numpy as np

from crane import description as desc
from services.coordinator.bunk import next_drop
from services.trajectory.motions import MotionPlanner, RefusedError
from services.trajectory.settings import Settings
from sim.deployment import plant_log_in_bunk
from sim.plant.plant import Plant
from sim.plant.settings import CameraSettings, PlantSettings
from sim.probe_grasp_holds import hold_schedule
from sim.replay_grasps import execute
from sim.scenes.model import LogSpec, Scene

JOINTS = desc.ACTUATED_JOINTS


def ground_loads(n: int, rng: random.Random, pairs: bool, max_length: float = 4.0) -> list[list[LogSpec]]:
    """n loads on a ring in front of the crane, radial: a log, or two touching side by side
    (lengths 2.5 m to max_length)."""
    loads = []
    for i in range(n):
        b, r = -0.85 + 2.05 * i / max(1, n - 1), rng.uniform(4.2, 5.2)
        d, length = rng.uniform(0.1, 0.3), rng.uniform(2.5, max_length)
        yaw = b + rng.uniform(-0.25, 0.25)
        centre = np.array([r * math.cos(b), r * math.sin(b)])
        if not pairs:
            loads.append([LogSpec(i, length, d, (*centre, d / 2), (0.0, 0.0, yaw))])
            continue
        d2 = rng.uniform(0.1, 0.3)
        side = np.array([-math.sin(yaw), math.cos(yaw)])
        loads.append([LogSpec(2 * i, length, d, (*(centre + (d / 2 + 0.005) * side), d / 2), (0.0, 0.0, yaw)),
                      LogSpec(2 * i + 1, rng.uniform(2.5, max_length), d2, (*(centre - (d2 / 2 + 0.005) * side), d2 / 2),
                              (0.0, 0.0, yaw))])
    return loads


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--loads", type=int, default=8)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--pairs", action="store_true")
    ap.add_argument("--clearance", type=float, default=0.35)
    ap.add_argument("--holds", type=float, default=0.0, help="mean s of sim time between bridge holds (0: none)")
    ap.add_argument("--off-centre", type=float, default=0.0, help="grasp up to this far off each log's middle, m")
    ap.add_argument("--max-length", type=float, default=4.0,
                    help="logs 2.5 m to this long, m (the yard's: 2.8, thesis 4.1.3)")
    args = ap.parse_args(argv)
    if args.off_centre < 0:
        ap.error(f"--off-centre must not be negative, got {args.off_centre}")
    rng = random.Random(args.seed)
    if args.max_length < 2.5:
        ap.error(f"--max-length must be at least 2.5, got {args.max_length}")
    loads = ground_loads(args.loads, rng, args.pairs, args.max_length)
    holding = hold_schedule(args.holds, random.Random(args.seed + 100))
    planner = MotionPlanner(Settings())
    plant = Plant(PlantSettings(seed=0), CameraSettings(crane_rate_hz=0, grapple_rate_hz=0))
    counted = 0
    try:
        plant.reset(Scene("bunk_fill", tuple(log for load in loads for log in load)), 0)
        plant.step(int(1.0 / plant.dt))
        enc = plant.encoder_joints()
        current = np.array([enc[j] for j in JOINTS])
        current = execute(plant, planner, planner.plan("home", current), current, holding)
        for k, load in enumerate(loads):
            now = {log.id: log for log in plant.logs()}
            lying = [now[s.id] for s in load]
            xy = np.mean([log.position[:2] for log in lying], axis=0)
            shift = rng.uniform(-args.off_centre, args.off_centre)
            xy = xy + shift * np.array([math.cos(lying[0].rpy[2]), math.sin(lying[0].rpy[2])])
            # a single log at its top; a pair between the two, at the higher one's axis
            top = lying[0].position[2] + lying[0].diameter / 2 if len(lying) == 1 else max(log.position[2] for log in lying)
            try:
                last = execute(plant, planner, planner.plan("grasp", current, (*xy, top), lying[0].rpy[2]),
                               current, holding)
            except RefusedError as exc:
                print(f"load {k}: grasp refused: {exc}")
                continue
            plant.step(int(1.0 / plant.dt))
            held = plant.grapple_truth().count
            last = execute(plant, planner, planner.plan("face", last), last, holding)
            drop = next_drop(counted, load[0].id, load[0].diameter, max(held, 1), args.clearance)
            if drop is None:
                print("bunk full")
                break
            last = execute(plant, planner, planner.plan("unload", last, drop.point, drop.yaw), last, holding)
            arrived = plant.grapple_truth().count
            current = execute(plant, planner, planner.plan("release", last), last, holding)
            plant.step(int(2.0 / plant.dt))
            counted += held
            in_the_bunk = sum(plant_log_in_bunk(log) for log in plant.logs())
            print(f"load {k}: grasped {shift:+.2f} m off its middle, held {held}, over the bunk {arrived}, "
                  f"counted {counted}, in the bunk {in_the_bunk}", flush=True)
    finally:
        plant.close()
    print(f"{'pairs' if args.pairs else 'single logs'}, clearance {args.clearance} m, holds {args.holds or 'none'}, "
          f"off centre up to {args.off_centre} m: "
          f"{in_the_bunk} of {counted} logs held are in the bunk")


if __name__ == "__main__":
    main()
