"""Probe: grasps of single ground logs in-process (plant, planner, executor), with and without
short crane holds like the CAN bridge's (valves latch the measured positions, tongs hold, the
executor told `holding`), at a random interval. Prints the logs held after the lift.

    python -m sim.probe_grasp_holds [--every 0 10 3] [--diameters 0.1 0.12] [--set plant.KEY=VALUE]

It showed why yard grasps missed far more often than in-process replays: with a hold every ~10 s
of sim time (what the stack's bridge did at feedback_timeout_s 0.1), 8 of 12 held; without, 12 of 12.
"""
from __future__ import annotations

import argparse
import math
import random

import numpy as np

from crane import description as desc
from services.trajectory.motions import MotionPlanner
from services.trajectory.settings import Settings
from sim.deployment import parse_overrides, unknown_overrides
from sim.plant.plant import Plant
from sim.plant.settings import CameraSettings, PlantSettings
from sim.replay_grasps import execute
from sim.scenes.model import LogSpec, Scene

JOINTS = desc.ACTUATED_JOINTS
LOGS = [((4.3, -1.2), -0.5), ((5.2, -0.6), 0.4), ((3.9, -0.3), 0.75), ((4.8, 1.0), -1.2)]


def hold_schedule(every_s: float, rng: random.Random):
    """holding(t) for holds of 0.09-0.2 s about every `every_s` s (0: never)."""
    if not every_s:
        return None
    state = {"next": None, "until": -math.inf}

    def holding(t: float) -> bool:
        if state["next"] is None:
            state["next"] = t + rng.uniform(0.0, every_s)
        if t >= state["next"]:
            state["until"] = t + rng.uniform(0.09, 0.2)
            state["next"] = t + rng.uniform(0.5, 2 * every_s)
        return t < state["until"]
    return holding


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--every", type=float, nargs="+", default=[0.0, 10.0], help="mean s of sim time between holds (0: none)")
    ap.add_argument("--diameters", type=float, nargs="+", default=[0.12, 0.17, 0.25])
    ap.add_argument("--set", action="append", default=[], metavar="plant.KEY=VALUE", help="a plant setting")
    args = ap.parse_args(argv)
    overrides = parse_overrides(args.set)
    unknown = unknown_overrides(overrides, {"plant": PlantSettings})
    if unknown:
        ap.error(f"--set: not plant settings: {unknown}")
    plant = Plant(PlantSettings(**{"seed": 0, **overrides.get("plant", {})}),
                  CameraSettings(crane_rate_hz=0, grapple_rate_hz=0))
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
                    home = execute(plant, planner, planner.plan("home", current), current)
                    execute(plant, planner, planner.plan("grasp", home, (x, y, d), yaw), home,
                            hold_schedule(every, rng))
                    plant.step(int(1.0 / plant.dt))
                    n += 1
                    held += plant.grapple_truth().count > 0
            print(f"holds every ~{every:g} s of sim time: {held} of {n} ground logs held after the lift", flush=True)
    finally:
        plant.close()


if __name__ == "__main__":
    main()
