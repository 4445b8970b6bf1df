"""Probe: grasps of single ground logs in-process (plant, planner, executor), with and without
short crane holds like the CAN bridge's (valves latch the measured positions, tongs hold, the
executor told `holding`), at a random interval. Prints the logs held after the lift.

    python -m sim.probe_grasp_holds [--every 0 10 3]

It showed why yard grasps missed far more often than in-process replays: with a hold every ~10 s
of sim time (what the stack's bridge did at feedback_timeout_s 0.1), 8 of 12 held; without, 12 of 12.
"""
from __future__ import annotations

import argparse
import math
import random

import numpy as np

from crane import description as desc
from services.trajectory.executor import Executor
from services.trajectory.motions import MotionPlanner
from services.trajectory.settings import Settings
from sim.plant.plant import Plant
from sim.plant.settings import CameraSettings, PlantSettings
from sim.scenes.model import LogSpec, Scene

JOINTS = desc.ACTUATED_JOINTS
HOLD = 2
LOGS = [((4.3, -1.2), -0.5), ((5.2, -0.6), 0.4), ((3.9, -0.3), 0.75), ((4.8, 1.0), -1.2)]


def run(plant: Plant, planner: MotionPlanner, steps, start, every_s: float, rng: random.Random) -> np.ndarray:
    s = planner.settings
    ex = Executor(steps, plant.time, start, s.tracking_tolerance, s.tracking_timeout_s, s.max_advance_s,
                  s.lag_slow, s.lag_stop)
    per_tick = max(1, int(round(1.0 / s.control_rate_hz / plant.dt)))
    began, hold_until, grapple = plant.time, -math.inf, None
    next_hold = plant.time + rng.uniform(0.0, every_s) if every_s else math.inf
    position = np.asarray(start, float)
    while plant.time - began < 60.0:
        enc = plant.encoder_joints()
        measured = np.array([enc[j] for j in JOINTS])
        if plant.time >= next_hold:            # the bridge holds: latch where the crane is
            hold_until = plant.time + rng.uniform(0.09, 0.2)
            next_hold = plant.time + rng.uniform(0.5, 2 * every_s)
            plant.set_joint_targets(dict(enc))
            plant.set_grapple(HOLD)
        holding = "held" if plant.time < hold_until else ""
        tick = ex.tick(plant.time, measured, holding)
        for command in tick.grapple:
            grapple = command
            if not holding:
                plant.set_grapple(command)
        if not holding:
            if grapple is not None:
                plant.set_grapple(grapple)
            plant.set_joint_targets(dict(zip(JOINTS, map(float, tick.position))))
        position = tick.position
        if tick.done or tick.failure:
            break
        plant.step(per_tick)
    return position


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--every", type=float, nargs="+", default=[0.0, 10.0], help="mean s of sim time between holds (0: none)")
    ap.add_argument("--diameters", type=float, nargs="+", default=[0.12, 0.17, 0.25])
    args = ap.parse_args(argv)
    plant = Plant(PlantSettings(seed=0), CameraSettings(crane_rate_hz=0, grapple_rate_hz=0))
    planner = MotionPlanner(Settings())
    try:
        for every in args.every:
            rng, held, n = random.Random(1), 0, 0
            for (x, y), yaw in LOGS:
                for d in args.diameters:
                    plant.reset(Scene("probe", (LogSpec(1, 2.6, d, (x, y, d / 2), (0.0, 0.0, yaw)),)), 0)
                    plant.step(int(1.0 / plant.dt))
                    enc = plant.encoder_joints()
                    current = np.array([enc[j] for j in JOINTS])
                    home = run(plant, planner, planner.plan("home", current), current, 0.0, rng)
                    run(plant, planner, planner.plan("grasp", home, (x, y, d), yaw), home, every, rng)
                    plant.step(int(1.0 / plant.dt))
                    n += 1
                    held += plant.grapple_truth().count > 0
            print(f"holds every ~{every:g} s of sim time: {held} of {n} ground logs held after the lift", flush=True)
    finally:
        plant.close()


if __name__ == "__main__":
    main()
