"""Loads grasped from random piles by the plant itself (in-process, no services).

`PileLoader` drives the plant through a plain operator-like grasp of one log (above it along its
axis, open, descend, close, hold, lift) and a drop in the bunk. The Table 5.2 protocol
(sim/eval_counting.py) counts such loads at the bunk; `generate` turns them into counting
training frames: what real grasps from piles hold (logs skewed in the tongs, sticking out,
tongs stopped half open on a crossed log), which the staged bundles of sim/grapple_dataset.py
(neat logs along the hinge axis) never show. Each load is photographed as the yard's verify sees
it (turned where it hangs above the pile to face the camera, as the trajectory service's `face`,
then settled) and from random reachable poses. Some grasps aim between two parallel neighbours,
as the yard's grasp planner does where a pile allows, for more loads of two and three.

    nice -n 10 python -m sim.pile_grasps --loads 400 --seed 1000 --out data/counting/grasped.npz
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
from tqdm import tqdm

from crane import description as desc
from crane.kinematics import UnreachableError, solve_grasp_ik, solve_ik
from models.counting.branch import COUNT_CLASSES
from sim.grapple_dataset import aim, random_pose, sample_of, save_samples
from sim.plant.plant import GRAPPLE_CLOSE, GRAPPLE_HOLD, GRAPPLE_OPEN, Plant
from sim.plant.settings import CameraSettings, PlantSettings
from sim.scenes import SceneError, random_scene

# The tong tips sweep 1.19 m below frame 7 half-way through closing (crane.description
# GRAPPLE.tip_depth at 0.7 rad), deeper than grasp_depth: keep them clear of the ground.
DEEPEST_TIP_M = max(desc.GRAPPLE.tip_depth(a) for a in np.linspace(0.0, 1.3, 131))
LIFT_HEIGHT_M = 2.8
# Neighbours a grasp may take together: parallel within 10 deg, centres within 0.45 m.
PAIR_YAW_RAD, PAIR_GAP_M = math.radians(10.0), 0.45
# The yard's verify pose: the held logs' axis (the grasp centre, grasp_depth below frame 7) at
# 2.0-2.4 m, about where the trajectory service lifts it (lift_height_m 2.2; less far out), turned
# to the camera (1-2 s), settled 0.5-1.5 s as the trajectory service's carry_settle_s plus the
# coordinator's perceive_settle_s.
VERIFY_CENTRE_HEIGHT_M, VERIFY_TURN_S, VERIFY_SETTLE_S = (2.0, 2.4), (1.0, 2.0), (0.5, 1.5)
MAX_COUNT = COUNT_CLASSES - 1    # the counting branch counts 0..3 logs and 4 or more


class PileLoader:
    """Grasp, lift, carry and drop with plain joint-space moves (IK per waypoint)."""

    def __init__(self, plant: Plant):
        self.plant = plant

    def move(self, point, yaw, seconds, settle=0.0, rotator_hint=0.0):
        sol = solve_ik(point, yaw, rotator_hint)
        self.plant.move_joints(sol.actuated(), seconds, settle)
        return sol

    def facing_yaw(self, point) -> float:
        """Hinge-axis yaw that turns the tongs' opening to the crane camera at `point`."""
        slew = solve_ik(point, 0.0).joints["slew"]
        cam = self.plant.kinematics.camera_pose({"slew": slew})[:3, 3]
        return math.atan2(point[1] - cam[1], point[0] - cam[0])

    def grasp_and_lift(self, position, yaw: float) -> None:
        """Close the tongs across a log axis through `position` (a log's centre, m) along `yaw`
        and lift the load."""
        plant = self.plant
        rotator = solve_grasp_ik(position, yaw).joints["rotator"]
        low = max(position[2] + desc.GRAPPLE.grasp_depth, DEEPEST_TIP_M + 0.03)
        above = (position[0], position[1], low + 1.0)
        self.move(above, yaw, 3.0, rotator_hint=rotator)
        plant.set_grapple(GRAPPLE_OPEN)
        plant.step(int(1.4 / plant.dt))
        self.move((above[0], above[1], low), yaw, 2.0, 0.5, rotator_hint=rotator)
        plant.set_grapple(GRAPPLE_CLOSE)
        plant.step(int(1.5 / plant.dt))
        plant.set_grapple(GRAPPLE_HOLD)
        self.move((above[0], above[1], LIFT_HEIGHT_M), yaw, 2.5, rotator_hint=rotator)

    def count_point(self) -> tuple[float, float, float]:
        drop = desc.BUNK.load_point()
        return drop[0], drop[1], drop[2] + 0.8

    def drop_in_bunk(self) -> None:
        self.move(self.count_point(), 0.0, 1.5, 0.5)   # logs along the bunk, then let go
        self.plant.set_grapple(GRAPPLE_OPEN)
        self.plant.step(int(2.0 / self.plant.dt))
        self.plant.set_grapple(GRAPPLE_HOLD)


def on_the_ground(plant: Plant) -> list:
    """Plant logs outside the bunk, still low (the piles)."""
    bx, by = desc.BUNK.centre
    return [log for log in plant.logs()
            if math.hypot(log.position[0] - bx, log.position[1] - by) > 2.0 and log.position[2] < 0.8]


def pick_target(logs: list, rng) -> object:
    """Mostly the topmost log; sometimes one of the next highest (varied loads)."""
    ranked = sorted(logs, key=lambda log: -log.position[2])
    return ranked[0] if rng.random() < 0.6 else ranked[int(rng.integers(0, min(3, len(ranked))))]


def grasp_aim(logs: list, rng, pair_fraction: float) -> tuple[np.ndarray, float]:
    """(centre, yaw) to grasp: a picked log's, or with probability `pair_fraction`, when a
    neighbour lies parallel (within PAIR_YAW_RAD) and close beside it (centres within
    PAIR_GAP_M), the middle of the two, so that the tongs close round both."""
    log = pick_target(logs, rng)
    yaw = log.rpy[2]
    if rng.random() < pair_fraction:
        def gap(other):
            turn = abs(math.remainder(other.rpy[2] - yaw, math.pi))
            return math.inf if other is log or turn > PAIR_YAW_RAD else float(np.linalg.norm(other.position[:2] - log.position[:2]))
        near = min(logs, key=gap)
        if gap(near) <= PAIR_GAP_M:
            return 0.5 * (log.position + near.position), yaw
    return np.asarray(log.position, float), yaw


def generate(loads: int, seed: int, out: Path, size: int = 128, frames_per_load: int = 4,
             facing_fraction: float = 0.7, grasps_per_scene: int = 4, verify_frames: int = 0,
             pair_fraction: float = 0.0) -> dict:
    """Grasp `loads` loads from random 1-3-pile scenes (scene seeds from `seed` up) and photograph
    each `verify_frames` times at the yard's verify pose (facing the camera above the pile, 0.4 s
    apart), then from `frames_per_load` random reachable poses (one for an empty grapple) after a
    real move there, swinging as the move leaves it; writes models/counting/dataset.py's .npz.
    `pair_fraction`: the share of grasps aimed between two parallel neighbours (grasp_aim)."""
    if loads < 1 or grasps_per_scene < 1 or frames_per_load < 0 or verify_frames < 0 or frames_per_load + verify_frames < 1:
        raise ValueError(f"need at least one load, grasp per scene and frame per load, got {loads} loads, "
                         f"{grasps_per_scene} grasps per scene, {frames_per_load} + {verify_frames} frames per load")
    rng = np.random.default_rng(seed)
    plant = Plant(PlantSettings(seed=seed), CameraSettings(grapple_size=size, crane_rate_hz=0, grapple_rate_hz=0))
    loader = PileLoader(plant)
    samples = []
    scene_seed, done, skipped = seed, 0, {"over_3": 0, "unreachable": 0, "no_frame": 0}
    bar = tqdm(total=loads, desc=f"grasped loads -> {out.name}")
    try:
        while done < loads:
            try:
                scene = random_scene(scene_seed, piles=(1, 3), min_gap=0.6)
            except SceneError:    # a layout that does not fit: the next seed
                scene_seed += 1
                continue
            scene_seed += 1
            plant.reset(scene, int(rng.integers(1 << 30)))
            for _ in range(grasps_per_scene):
                logs = on_the_ground(plant)
                if not logs or done >= loads:
                    break
                try:
                    loader.grasp_and_lift(*grasp_aim(logs, rng, pair_fraction))
                except UnreachableError:
                    skipped["unreachable"] += 1
                    continue
                held = plant.grapple_truth().count
                done += 1
                bar.update()
                if held <= MAX_COUNT:
                    for sample in photograph_verify(plant, loader, rng, verify_frames if held else min(verify_frames, 1)):
                        samples.append(sample)
                for _ in range(frames_per_load if held else min(frames_per_load, 1)):
                    if held > MAX_COUNT:
                        skipped["over_3"] += 1
                        break
                    sample = photograph(plant, loader, rng, facing_fraction)
                    if sample is None:
                        skipped["no_frame"] += 1
                    else:
                        samples.append(sample)
                try:
                    loader.drop_in_bunk()
                except UnreachableError:
                    plant.set_grapple(GRAPPLE_OPEN)
                    plant.step(int(2.0 / plant.dt))
    finally:
        bar.close()
        plant.close()
    return save_samples(samples, out, f"from {loads} loads, skipped {skipped}")


def photograph_verify(plant: Plant, loader: PileLoader, rng, frames: int) -> list[dict]:
    """`frames` frames 0.4 s apart of the load turned where it hangs above the pile to face the
    camera and settled, as the yard's verify counts it (none if that pose is out of reach)."""
    if frames == 0:
        return []
    joints = plant.encoder_joints()
    here = plant.kinematics.frame_pose(joints, "rotator_link")[:3, 3]
    point = (float(here[0]), float(here[1]), float(rng.uniform(*VERIFY_CENTRE_HEIGHT_M)) + desc.GRAPPLE.grasp_depth)
    try:
        loader.move(point, loader.facing_yaw(point), float(rng.uniform(*VERIFY_TURN_S)),
                    float(rng.uniform(*VERIFY_SETTLE_S)), rotator_hint=joints["rotator"])
    except UnreachableError:
        return []
    out = []
    for i in range(frames):
        if i:
            plant.step(int(0.4 / plant.dt))
        truth, frame = plant.grapple_truth(), plant.render_grapple_camera()
        if frame is not None and truth.count <= MAX_COUNT and (frame.segmentation == 1).any():
            out.append(sample_of(plant, frame, truth, True))
    return out


def photograph(plant: Plant, loader: PileLoader, rng, facing_fraction: float) -> dict | None:
    """Carry the load to a random reachable pose, let it settle a random while, render."""
    pose = random_pose(rng, rng.random() < facing_fraction, swinging=False)
    try:
        slew = solve_ik(pose.point, 0.0).joints["slew"]
        pose = aim(pose, plant.kinematics.camera_pose({"slew": slew})[:2, 3], rng)
        loader.move(pose.point, pose.yaw, float(rng.uniform(2.0, 3.5)), float(rng.uniform(0.0, 2.0)))
    except UnreachableError:
        return None
    truth = plant.grapple_truth()
    frame = plant.render_grapple_camera()
    if frame is None or truth.count > MAX_COUNT or not (frame.segmentation == 1).any():
        return None
    return sample_of(plant, frame, truth, pose.facing)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--loads", type=int, default=400)
    ap.add_argument("--seed", type=int, default=1000, help="first scene seed (Table 5.2's sets use seeds below 100)")
    ap.add_argument("--out", type=Path, default=Path("data/counting/grasped.npz"))
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--frames-per-load", type=int, default=4, help="frames per load from random poses")
    ap.add_argument("--verify-frames", type=int, default=0, help="frames per load at the yard's verify pose")
    ap.add_argument("--pairs", type=float, default=0.0, help="share of grasps aimed between two parallel logs")
    args = ap.parse_args(argv)
    if args.verify_frames < 0 or not 0 <= args.pairs <= 1:
        ap.error(f"--verify-frames must be >= 0 and --pairs in [0, 1], got {args.verify_frames}, {args.pairs}")
    generate(args.loads, args.seed, args.out, args.size, args.frames_per_load,
             verify_frames=args.verify_frames, pair_fraction=args.pairs)


if __name__ == "__main__":
    main()
