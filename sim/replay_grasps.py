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
from services.coordinator.bunk import next_drop
from services.coordinator.settings import Settings as CoordinatorSettings
from sim.deployment import plant_log_in_bunk, parse_overrides, unknown_overrides
from sim.plant.plant import Plant
from sim.plant.settings import CameraSettings, PlantSettings
from sim.scenes import table43_scene
from schemas.grapple import HOLD as GRAPPLE_HOLD

JOINTS = desc.ACTUATED_JOINTS
MOTION_LIMIT_S = 60.0
# A log this far from the slew axis after an attempt was thrown by the physics (scenes lie within 9 m).
FLUNG_M = 12.0


def replay(plant: Plant, planner: MotionPlanner, config: int, attempt: int, grasp, seed: int = 0,
           unload: bool = False, drop_clearance: float = 0.85) -> dict[str, int]:
    """Logs held after grasping `grasp` (x, y, z, yaw) in attempt `attempt` of `config`, starting,
    as the stack's cycle does, with a move to the trajectory's home: {"lift": n}. With `unload`,
    the load then goes on as the yard's cycle takes it (face the camera, transfer over an empty
    bunk, lower, open) and the counts after each are added: "face", "transfer" (held just before
    the tongs open) and "bunk" (logs lying in the bunk afterwards), the tongs opening with the lowest log `drop_clearance` above the bed."""
    plant.reset(table43_scene(config, attempt, seed), seed)
    encoders = plant.encoder_joints()
    current = np.array([encoders[j] for j in JOINTS])
    home = execute(plant, planner, planner.plan("home", current), current)
    last = execute(plant, planner, planner.plan("grasp", home, grasp[:3], grasp[3]), home)
    plant.step(int(1.0 / plant.dt))
    counts = {"lift": plant.grapple_truth().count}
    if not unload or not counts["lift"]:
        return with_flung(plant, counts)
    last = execute(plant, planner, planner.plan("face", last), last)
    counts["face"] = plant.grapple_truth().count
    diameter = float(np.mean([log.diameter for log in plant.logs()]))
    drop = next_drop(0, 0, diameter, counts["face"], drop_clearance)
    last = execute(plant, planner, planner.plan("unload", last, drop.point, drop.yaw), last)
    counts["transfer"] = plant.grapple_truth().count
    execute(plant, planner, planner.plan("release", last), last)
    plant.step(int(2.0 / plant.dt))
    counts["bunk"] = sum(plant_log_in_bunk(log) for log in plant.logs())
    return with_flung(plant, counts)


def with_flung(plant: Plant, counts: dict[str, int]) -> dict[str, int]:
    """`counts`, with "flung": the logs thrown far off by a physics blow-up, if any."""
    flung = sum(float(np.hypot(*log.position[:2])) > FLUNG_M for log in plant.logs())
    return {**counts, "flung": flung} if flung else counts


def execute(plant: Plant, planner: MotionPlanner, steps, start, holding=None, observe=None) -> np.ndarray:
    """Run motion steps on the plant at the control rate, as the trajectory service does; the
    last setpoint. `holding(t)`: whether the CAN bridge holds the crane at plant time t (the
    valves latch where the crane is, the tongs hold, the executor is told), None: never.
    `observe(plant)`: called at every control tick (a probe's recorder), None: nothing."""
    s = planner.settings
    executor = Executor(steps, plant.time, start, s.tracking_tolerance, s.tracking_timeout_s,
                        s.max_advance_s, s.lag_slow, s.lag_stop)
    per_tick = max(1, int(round(1.0 / s.control_rate_hz / plant.dt)))
    began, position = plant.time, np.asarray(start, float)
    held, grapple = False, None
    while plant.time - began < MOTION_LIMIT_S:
        encoders = plant.encoder_joints()
        now_held = bool(holding and holding(plant.time))
        if now_held and not held:
            plant.set_joint_targets(dict(encoders))
            plant.set_grapple(GRAPPLE_HOLD)
        elif held and not now_held and grapple is not None:
            plant.set_grapple(grapple)
        held = now_held
        tick = executor.tick(plant.time, np.array([encoders[j] for j in JOINTS]), "held" if held else "")
        for command in tick.grapple:
            grapple = command
            if not held:
                plant.set_grapple(command)
        position = tick.position
        if not held:
            plant.set_joint_targets(dict(zip(JOINTS, map(float, position))))
        if observe is not None:
            observe(plant)
        if tick.done or tick.failure:
            break
        plant.step(per_tick)
    return position


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("table44", type=Path, help="a table44.json of sim.eval_loading")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a trajectory, coordinator or plant setting")
    ap.add_argument("--shift-mm", type=float, default=0.0, help="move every grasp this far in base x")
    ap.add_argument("--unload", action="store_true",
                    help="carry each load on into the bunk and count what each phase lost")
    ap.add_argument("--limit", type=int, default=0, help="replay only the first N attempts")
    args = ap.parse_args(argv)
    overrides = parse_overrides(args.set)
    unknown = unknown_overrides(overrides, {"trajectory": Settings, "coordinator": CoordinatorSettings,
                                            "plant": PlantSettings})
    if unknown:
        raise SystemExit(f"--set: not trajectory, coordinator or plant settings: {unknown}")
    planner = MotionPlanner(Settings(**overrides.get("trajectory", {})))
    coordinator = CoordinatorSettings(**overrides.get("coordinator", {}))
    try:
        attempts = [(int(a["config"]), int(a["attempt"]), [float(v) for v in a["grasp"]])
                    for a in json.loads(args.table44.read_text())["attempts"]]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise SystemExit(f"{args.table44}: not a table44.json of sim.eval_loading "
                         f"(attempts with config, attempt, grasp): {exc!r}") from None
    plant = Plant(PlantSettings(**{"seed": 0, **overrides.get("plant", {})}),
                  CameraSettings(crane_rate_hz=0, grapple_rate_hz=0))
    if args.limit > 0:
        attempts = attempts[:args.limit]
    try:
        held = []
        for config, attempt, grasp in attempts:
            grasp[0] += args.shift_mm / 1000.0
            counts = replay(plant, planner, config, attempt, grasp, unload=args.unload,
                            drop_clearance=coordinator.bunk_drop_clearance_m)
            held.append((config, attempt, counts))
            print(f"config {config} attempt {attempt}: " + ", ".join(f"{k} {v}" for k, v in counts.items()),
                  flush=True)
    finally:
        plant.close()
    failed = [(c, k) for c, k, n in held if n["lift"] == 0]
    print(f"{overrides or 'defaults'}: held a log in {len(held) - len(failed)} of {len(held)}; none in {failed}")
    if args.unload:
        lifted = [n for _, _, n in held if n["lift"]]
        for phase, before in (("face", "lift"), ("transfer", "face"), ("bunk", "transfer")):
            lost = sum(n[before] > n[phase] for n in lifted)
            print(f"  {phase}: lost logs in {lost} of {len(lifted)} loads "
                  f"({sum(n[before] - n[phase] for n in lifted)} logs)")
        print(f"  in the bunk: {sum(n['bunk'] for n in lifted)} of {sum(n['lift'] for n in lifted)} lifted logs; "
              f"logs flung beyond {FLUNG_M:.0f} m: {sum(n.get('flung', 0) for _, _, n in held)}")

if __name__ == "__main__":
    main()
