"""Grapple dataset from the pybullet plant (thesis 5.3.2, Dataset 2/3, plus the 6.2 future work).

Each sample: the crane is put (IK, joints reset) with the grapple at a random reachable point in
the working area, usually turned to face the camera (the crane camera looks along the tong hinge
axis, so the tongs show their opening), sometimes turned away and/or swinging on its passive
joints. 0..4 logs (4 of thinner ones) are laid between the open tongs and the tongs are closed on them by force
(gravity off while they close, so the logs cannot drop before they are caught; then gravity on
and the load settles); empty grapples get a random opening anywhere in -72.8..146.2 cm. Logs on
the ground below are distractors (background). Labels come from the plant's truth: pybullet
segmentation (0 background, 1 grapple, 2 held logs), the tip-to-tip opening from the tong joints,
the count of held logs. A sample whose logs are not all held (one slipped out) is drawn again.

    nice -n 10 python -m sim.grapple_dataset --count 2400 --seed 1 --out data/counting/train.npz
"""
from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as p
from tqdm import tqdm

from crane import description as desc
from crane.kinematics import UnreachableError, plumb_passive, solve_ik, wrap_angle
from crane.urdf import rot_y, rot_z
from sim.plant.plant import GRAPPLE_CLOSE, GRAPPLE_HOLD, Plant
from sim.plant.settings import PRESETS, CameraSettings, PlantSettings
from sim.scenes import LogSpec, Scene

LENGTH_RANGE = (2.5, 2.8)       # thesis 4.1.3 logs
DIAMETER_RANGE = (0.1, 0.3)
# Where the held bundle sits in frame 7 (z down, y across the tongs): in the bowl of the tongs.
BUNDLE_DEPTH = 0.80             # m below frame 7, bottom of the bundle
# Rows of a held bundle of more than 3 logs, bottom first (of thinner logs; bundles of 5 and 6 rarely
# stayed in the tongs: 0 and 1 in 15).
ROWS = {4: (2, 2)}
BIG_LOAD_DIAMETER = (0.1, 0.2)
MAX_HELD = max(ROWS)             # 0..3 as the thesis, then ROWS
HEIGHT_RANGE = (1.6, 3.2)       # m, frame 7 above ground (the load clears the ground)
# Skewed loads (generate's `skewed` share): logs held off the hinge axis as grasps from piles hold
# them (sim/pile_grasps.py frames: crossed, pitched, gripped near one end): sigma of the turn about
# frame 7's z and y, and the shift along the axis, uniform within +-SKEW_ALONG_M.
SKEW_YAW_RAD, SKEW_PITCH_RAD, SKEW_ALONG_M = math.radians(15.0), math.radians(12.0), 0.8
CLOSE_S, SETTLE_S = 1.4, 0.35


@dataclass(frozen=True)
class Pose:
    point: tuple[float, float, float]    # frame 7 in the base frame
    yaw: float                           # x7 (hinge axis) yaw
    swing: tuple[float, float]           # passive offsets from plumb (pitch, roll), rad
    swing_rate: tuple[float, float]      # rad/s
    facing: bool


def random_pose(rng, facing: bool, swinging: bool) -> Pose:
    radius = rng.uniform(*desc.WORKING_AREA_RADIUS)
    bearing = rng.uniform(*desc.WORKING_AREA_BEARING)
    point = (radius * math.cos(bearing), radius * math.sin(bearing), rng.uniform(*HEIGHT_RANGE))
    swing = tuple(rng.uniform(-0.35, 0.35, 2)) if swinging else (0.0, 0.0)
    rate = tuple(rng.uniform(-0.6, 0.6, 2)) if swinging else (0.0, 0.0)
    return Pose(point, 0.0, swing, rate, facing)


def aim(pose: Pose, camera_xy, rng) -> Pose:
    """Turn the hinge axis along the camera's line of sight (facing), or anywhere else."""
    sight = math.atan2(pose.point[1] - camera_xy[1], pose.point[0] - camera_xy[0])
    if pose.facing:
        yaw = sight + rng.normal(0.0, 0.08)
    else:
        yaw = sight + rng.uniform(0.35, math.pi - 0.35)   # at least 20 deg from facing
    return Pose(pose.point, wrap_angle(yaw), pose.swing, pose.swing_rate, pose.facing)


def bundle(n: int, rng) -> list[tuple[float, float, float, float]]:
    """(across, depth below frame 7, along, diameter) of n logs packed in the tongs' bowl; four or
    more logs are thinner (BIG_LOAD_DIAMETER, or they do not fit), in rows from the bottom (ROWS)."""
    d = rng.uniform(*(DIAMETER_RANGE if n <= 3 else BIG_LOAD_DIAMETER), n)
    if n == 0:
        return []
    if n == 1:
        centres = [(rng.uniform(-0.05, 0.05), BUNDLE_DEPTH - d[0] / 2)]
    elif n == 2:
        half = (d[0] + d[1]) / 4 + 0.01
        centres = [(-half, BUNDLE_DEPTH - d[0] / 2), (half, BUNDLE_DEPTH - d[1] / 2)]
    elif n == 3:
        half = (d[0] + d[1]) / 4 + 0.01
        top = BUNDLE_DEPTH - max(d[0], d[1]) - d[2] / 2 + 0.02
        centres = [(-half, BUNDLE_DEPTH - d[0] / 2), (half, BUNDLE_DEPTH - d[1] / 2),
                   (rng.uniform(-0.04, 0.04), top)]
    else:
        centres = _rows(d, rng)
    return [(a, z, rng.uniform(-0.5, 0.5), float(di)) for (a, z), di in zip(centres, d)]


def _rows(d: np.ndarray, rng) -> list[tuple[float, float]]:
    """(across, depth) of logs of diameters `d` in ROWS[len(d)], each row above the one below."""
    centres, k, floor = [], 0, BUNDLE_DEPTH
    for width in ROWS[len(d)]:
        row = d[k:k + width]
        across = np.cumsum(np.concatenate([[0.0], 0.5 * (row[:-1] + row[1:]) + 0.01]))
        across += rng.uniform(-0.04, 0.04) - across.mean() if width == 1 else -across.mean()
        centres += [(float(a), floor - di / 2) for a, di in zip(across, row)]
        floor -= float(row.max()) + 0.01          # the next row on top (the tongs squeeze it down)
        k += width
    return centres


def ground_logs(rng, point, first_id: int) -> list[LogSpec]:
    """0..3 logs lying on the ground near the grapple's footprint (background in the labels)."""
    out = []
    for i in range(rng.integers(0, 4)):
        d = float(rng.uniform(*DIAMETER_RANGE))
        x, y = point[0] + rng.uniform(-1.5, 1.5), point[1] + rng.uniform(-1.5, 1.5)
        out.append(LogSpec(first_id + i, float(rng.uniform(*LENGTH_RANGE)), d, (x, y, d / 2 + 0.005),
                           (0.0, 0.0, float(rng.uniform(-math.pi, math.pi)))))
    return out


class GrappleStager:
    """Puts the plant's grapple in a pose holding n logs (own code on the Plant's pybullet handles)."""

    def __init__(self, plant: Plant):
        self.plant = plant
        self.cid = plant.client

    def _reset_joint(self, name: str, value: float, velocity: float = 0.0) -> None:
        p.resetJointState(self.plant.crane, self.plant.joint_index[name], value, velocity,
                          physicsClientId=self.cid)

    def joints_for(self, pose: Pose) -> dict[str, float]:
        joints = dict(solve_ik(pose.point, pose.yaw).joints)
        plumb = plumb_passive(joints)
        joints["grapple_pitch"] = plumb["grapple_pitch"] + pose.swing[0]
        joints["grapple_roll"] = plumb["grapple_roll"] + pose.swing[1]
        return joints

    def stage(self, pose: Pose, n_logs: int, opening_cm: float, rng, seed: int, skewed: bool = False) -> None:
        """Reset the plant with the held logs and the ground logs, pose the crane, grasp.
        `skewed`: each log turned off the hinge axis and shifted along it (SKEW_*), as loads
        grasped from piles hang, not a neat bundle."""
        plant = self.plant
        joints = self.joints_for(pose)
        frame7 = plant.kinematics.frame_pose(joints, "rotator_link")
        held = []
        for i, (across, depth, along, diameter) in enumerate(bundle(n_logs, rng)):
            turn = np.eye(3)
            if skewed:
                along = float(rng.uniform(-SKEW_ALONG_M, SKEW_ALONG_M))
                turn = rot_z(float(rng.normal(0.0, SKEW_YAW_RAD))) @ rot_y(float(rng.normal(0.0, SKEW_PITCH_RAD)))
            centre = frame7[:3, :3] @ np.array([along, across, depth]) + frame7[:3, 3]
            axis = frame7[:3, :3] @ turn[:, 0]
            yaw = math.atan2(axis[1], axis[0])
            pitch = math.atan2(-axis[2], math.hypot(axis[0], axis[1]))
            held.append(LogSpec(i, float(rng.uniform(*LENGTH_RANGE)), diameter,
                                tuple(float(c) for c in centre), (0.0, pitch, yaw)))
        scene = Scene("grapple_sample", tuple(held + ground_logs(rng, pose.point, 100)))
        plant.reset(scene, seed)
        for name in desc.ACTUATED_JOINTS:
            self._reset_joint(name, joints[name])
        self._reset_joint("grapple_pitch", joints["grapple_pitch"], pose.swing_rate[0])
        self._reset_joint("grapple_roll", joints["grapple_roll"], pose.swing_rate[1])
        plant.set_joint_targets({n: joints[n] for n in desc.ACTUATED_JOINTS})
        plant._targets = {n: joints[n] for n in desc.ACTUATED_JOINTS}
        lo, hi = desc.GRAPPLE.tong_limits
        if n_logs == 0:
            angle = desc.GRAPPLE.angle_for_opening(opening_cm)
            for name in desc.TONG_JOINTS:
                self._reset_joint(name, min(max(angle, lo), hi))
            plant.set_grapple(GRAPPLE_HOLD)
            plant.step(int(SETTLE_S * plant.settings.physics_hz))
            return
        for name in desc.TONG_JOINTS:
            self._reset_joint(name, hi)
        # Gravity off while the tongs close: the logs float until the tongs catch them.
        p.setGravity(0, 0, 0, physicsClientId=self.cid)
        plant.set_grapple(GRAPPLE_CLOSE)
        plant.step(int(CLOSE_S * plant.settings.physics_hz))
        p.setGravity(0, 0, -9.81, physicsClientId=self.cid)
        plant.step(int(SETTLE_S * plant.settings.physics_hz))


def generate(count: int, seed: int, out: Path, size: int = 128, counts=(0.4, 0.2, 0.2, 0.2),
             facing_fraction: float = 0.7, swinging_fraction: float = 0.3,
             facing_only: bool = False, still: bool = False, balanced: bool = False,
             loads: tuple[int, ...] = (1, 2, 3), empty_half: bool = True, preset: str = "ideal",
             noise_scale: float = 1.0, skewed: float = 0.0) -> dict:
    """Write `count` samples to `out` (.npz, see models/counting/dataset.py); returns the arrays.
    `counts`: the share of each load size 0, 1, 2, ... (up to MAX_HELD logs).

    `balanced`: exact shares as in Table 5.1: half empty (unless not `empty_half`), the rest evenly
    over `loads` (a sixth each of 1, 2, 3). `preset`, `noise_scale`: the cameras' model ([cameras]).
    `skewed`: the share of loads staged skewed (GrappleStager.stage); 0 draws exactly as before."""
    if not 0 < len(counts) <= MAX_HELD + 1 or not set(loads) <= set(range(1, MAX_HELD + 1)):
        raise ValueError(f"loads of 0..{MAX_HELD} logs only (counts {counts}, loads {loads})")
    rng = np.random.default_rng(seed)
    settings = PlantSettings(settle_s=0.0, seed=seed)
    plant = Plant(settings, CameraSettings(grapple_size=size, crane_rate_hz=0, grapple_rate_hz=0, preset=preset,
                                           noise_scale=noise_scale))
    stager = GrappleStager(plant)
    camera_xy = plant.camera_pose()[:2, 3]   # moves with slew; refined per pose below
    if balanced:
        n_empty = count // 2 if empty_half else 0
        plan = [0] * n_empty + [k for k in loads for _ in range((count - n_empty) // len(loads))]
        plan += [0] * (count - len(plan))
    else:
        plan = list(rng.choice(len(counts), size=count, p=np.asarray(counts) / sum(counts)))
    samples = []
    rejected = 0
    try:
        for n_logs in tqdm(plan, desc=f"grapple samples -> {out.name}"):
            while True:
                facing = facing_only or rng.random() < facing_fraction
                swinging = (not still) and rng.random() < swinging_fraction
                pose = random_pose(rng, facing, swinging)
                try:
                    slew = solve_ik(pose.point, 0.0).joints["slew"]
                except UnreachableError:
                    rejected += 1
                    continue
                camera_xy = plant.kinematics.camera_pose({"slew": slew})[:2, 3]
                pose = aim(pose, camera_xy, rng)
                opening = float(rng.uniform(desc.GRAPPLE.opening_min_cm, desc.GRAPPLE.opening_max_cm))
                skew = bool(skewed) and rng.random() < skewed
                try:
                    stager.stage(pose, int(n_logs), opening, rng, int(rng.integers(1 << 30)), skew)
                except UnreachableError:
                    rejected += 1
                    continue
                truth = plant.grapple_truth()
                frame = plant.render_grapple_camera()
                if truth.count != n_logs or frame is None or not (frame.segmentation == 1).any():
                    rejected += 1
                    continue
                break
            samples.append(sample_of(plant, frame, truth, pose.facing))
    finally:
        plant.close()
    return save_samples(samples, out, f"{rejected} draws rejected (unreachable or a log not held)")


def sample_of(plant: Plant, frame, truth, facing: bool) -> dict:
    """One dataset sample (models/counting/dataset.py fields) of a grapple frame and the truth."""
    passive = plant.joint_positions(desc.PASSIVE_JOINTS)
    plumb = plumb_passive(plant.encoder_joints())
    return {"rgb": frame.rgb, "depth": frame.depth, "labels": frame.segmentation.astype(np.uint8),
            "opening_cm": truth.opening_cm, "count": truth.count, "facing": facing,
            "swing_rad": math.hypot(passive["grapple_pitch"] - plumb["grapple_pitch"],
                                    passive["grapple_roll"] - plumb["grapple_roll"])}


def save_samples(samples: list[dict], out: Path, remark: str) -> dict:
    """Write samples as one .npz (models/counting/dataset.py); returns the arrays."""
    if not samples:
        raise ValueError(f"{out}: no sample to write ({remark})")
    result = {k: np.stack([smp[k] for smp in samples]) for k in samples[0]}
    result["opening_cm"] = result["opening_cm"].astype(np.float32)
    result["count"] = result["count"].astype(np.uint8)
    result["depth"] = result["depth"].astype(np.float32)
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out, **result)
    print(f"wrote {out}: {len(samples)} samples, counts "
          f"{np.bincount(result['count'], minlength=MAX_HELD + 1).tolist()}; {remark}")
    return result


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--count", type=int, default=2400)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", type=Path, default=Path("data/counting/train.npz"))
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--facing-fraction", type=float, default=0.7)
    ap.add_argument("--swinging-fraction", type=float, default=0.3)
    ap.add_argument("--counts", type=float, nargs="+", default=[0.4, 0.2, 0.2, 0.2],
                    help=f"share of loads of 0, 1, 2, ... logs (up to {MAX_HELD})")
    ap.add_argument("--preset", choices=PRESETS, default="ideal", help="the cameras' model ([cameras] preset)")
    ap.add_argument("--noise-scale", type=float, default=1.0, help="zed2i: multiplies every noise magnitude")
    ap.add_argument("--skewed", type=float, default=0.0, help="share of loads held skewed, as grasps from piles hold them")
    args = ap.parse_args(argv)
    if not args.noise_scale >= 0:
        ap.error(f"--noise-scale must be >= 0, got {args.noise_scale}")
    if not 0 <= args.skewed <= 1:
        ap.error(f"--skewed must be in [0, 1], got {args.skewed}")
    generate(args.count, args.seed, args.out, args.size, counts=tuple(args.counts),
             facing_fraction=args.facing_fraction, swinging_fraction=args.swinging_fraction,
             preset=args.preset, noise_scale=args.noise_scale, skewed=args.skewed)


if __name__ == "__main__":
    main()
