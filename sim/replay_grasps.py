"""Replay Table 4.4 grasps in-process: the plant, the trajectory service's planner and executor,
no other services (a quick look at how the grasp motion behaves; the stack's figures are in
sim/eval_loading.py).

Each attempt of a table44.json (its config, attempt and stack-chosen grasp) is replayed from the
home pose: grasp phases planned by `MotionPlanner.grasp`, stepped by `Executor` at the control
rate on the plant's clock; the result is the number of logs held after the lift.

    python -m sim.replay_grasps sim/results/loading/table44.json --set trajectory.creep_m=0.2 --shift-mm 2
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from crane import description as desc
from services.trajectory.executor import Executor
from services.trajectory.motions import MotionPlanner
from services.trajectory.settings import Settings
from sim.deployment import parse_overrides
from sim.plant.plant import Plant
from sim.plant.settings import CameraSettings, PlantSettings
from sim.scenes import table43_scene

JOINTS = desc.ACTUATED_JOINTS
MOTION_LIMIT_S = 60.0


def replay(plant: Plant, planner: MotionPlanner, config: int, attempt: int, grasp, seed: int = 0) -> int:
    """Logs held after grasping `grasp` (x, y, z, yaw) in attempt `attempt` of `config`, starting,
    as the stack's cycle does, with a move to the trajectory's home."""
    plant.reset(table43_scene(config, attempt, seed), seed)
    encoders = plant.encoder_joints()
    current = np.array([encoders[j] for j in JOINTS])
    home = execute(plant, planner, planner.plan("home", current), current)
    execute(plant, planner, planner.plan("grasp", home, grasp[:3], grasp[3]), home)
    plant.step(int(1.0 / plant.dt))
    return plant.grapple_truth().count


def execute(plant: Plant, planner: MotionPlanner, steps, start) -> np.ndarray:
    """Run motion steps on the plant at the control rate, as the trajectory service does; the
    last setpoint."""
    s = planner.settings
    executor = Executor(steps, plant.time, start, s.tracking_tolerance, s.tracking_timeout_s,
                        s.max_advance_s, s.lag_slow, s.lag_stop)
    per_tick = max(1, int(round(1.0 / s.control_rate_hz / plant.dt)))
    began, position = plant.time, np.asarray(start, float)
    while plant.time - began < MOTION_LIMIT_S:
        encoders = plant.encoder_joints()
        tick = executor.tick(plant.time, np.array([encoders[j] for j in JOINTS]))
        for command in tick.grapple:
            plant.set_grapple(command)
        position = tick.position
        plant.set_joint_targets(dict(zip(JOINTS, map(float, position))))
        if tick.done or tick.failure:
            break
        plant.step(per_tick)
    return position


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("table44", type=Path, help="a table44.json of sim.eval_loading")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a trajectory setting")
    ap.add_argument("--shift-mm", type=float, default=0.0, help="move every grasp this far in base x")
    args = ap.parse_args(argv)
    overrides = parse_overrides(args.set)
    unknown = [f"{section}.{key}" for section, values in overrides.items() for key in values
               if section != "trajectory" or key not in Settings.__dataclass_fields__]
    if unknown:
        raise SystemExit(f"--set: not trajectory settings: {unknown}")
    overrides = overrides.get("trajectory", {})
    planner = MotionPlanner(Settings(**overrides))
    try:
        attempts = [(int(a["config"]), int(a["attempt"]), [float(v) for v in a["grasp"]])
                    for a in json.loads(args.table44.read_text())["attempts"]]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise SystemExit(f"{args.table44}: not a table44.json of sim.eval_loading "
                         f"(attempts with config, attempt, grasp): {exc!r}") from None
    plant = Plant(PlantSettings(seed=0), CameraSettings(crane_rate_hz=0, grapple_rate_hz=0))
    try:
        held = []
        for config, attempt, grasp in attempts:
            grasp[0] += args.shift_mm / 1000.0
            held.append((config, attempt, replay(plant, planner, config, attempt, grasp)))
            print(f"config {config} attempt {attempt}: {held[-1][2]} held", flush=True)
    finally:
        plant.close()
    failed = [(c, k) for c, k, n in held if n == 0]
    print(f"{overrides or 'defaults'}: held a log in {len(held) - len(failed)} of {len(held)}; none in {failed}")


if __name__ == "__main__":
    main()
