"""Probe: how the passive grapple swings in the moves of a loading cycle, in-process (plant,
planner, executor, no stack). It measures the pendulum the trajectory's input shaper is tuned to
and what the shaper leaves of the swing.

    python -m sim.probe_swing [--loads 4] [--seed 1] [--set 'trajectory.swing_shaper="zvd"']

Each load is a log on the ground in front of the crane: grasped, turned to face the camera,
carried over the bunk and lowered (one move each), then released. Before it the empty grapple
looks 1 rad aside and back. Per move it prints the largest tilt from plumb during the move, the
tilt as it ends, the largest tilt over the `--hold` s after (the crane still, which is where the
tongs open or the descent begins), the swing's period from its zero crossings and its damping
ratio from the decay of its peaks. The passive joints are plant truth (a probe).
"""
from __future__ import annotations

import argparse
import math
import random

import numpy as np

from crane import description as desc
from crane.kinematics import plumb_passive
from services.coordinator.bunk import next_drop
from services.trajectory.motions import MotionPlanner, RefusedError
from services.trajectory.settings import Settings
from sim.cycle_phases import grapple_tilt
from sim.deployment import parse_overrides
from sim.plant.plant import Plant
from sim.plant.settings import CameraSettings, PlantSettings
from sim.probe_bunk_fill import ground_loads
from sim.replay_grasps import execute
from sim.scenes.model import Scene

JOINTS = desc.ACTUATED_JOINTS


def swing_figures(times, tilts, pitch, roll, ended: float) -> dict[str, float]:
    """Peak tilt (rad, grapple_tilt) during the move (t < ended), at its end and after it (deg);
    the period (s) from the zero crossings after the end of the axis (pitch from plumb, or roll)
    that swings more there, and the damping ratio from the logarithmic decrement of its
    successive peaks (nan when too few)."""
    t, a, b = (np.asarray(v, float) for v in (times, pitch, roll))
    tilt = np.degrees(np.asarray(tilts, float))
    during, after = t < ended, t >= ended
    out = {"peak": float(tilt[during].max()) if during.any() else math.nan,
           "at_end": float(tilt[after][0]) if after.any() else math.nan,
           "residual": float(tilt[after].max()) if after.any() else math.nan,
           "period": math.nan, "damping": math.nan}
    if after.sum() < 10:
        return out
    ta = t[after]
    axis = a[after] if np.ptp(a[after]) >= np.ptp(b[after]) else b[after]
    axis = axis - axis.mean()
    crossings = ta[1:][np.signbit(axis[1:]) != np.signbit(axis[:-1])]
    if len(crossings) >= 3:
        out["period"] = float(2.0 * np.median(np.diff(crossings)))
    peaks = [np.abs(axis[(ta >= c0) & (ta < c1)]).max() for c0, c1 in zip(crossings[:-1], crossings[1:])]
    peaks = [p for p in peaks if p > 1e-4]
    if len(peaks) >= 3:
        # half-period peaks: delta per full period = 2 * mean log ratio of consecutive ones
        delta = 2.0 * float(np.mean(np.log(np.asarray(peaks[:-1]) / np.asarray(peaks[1:]))))
        out["damping"] = delta / math.sqrt(4 * math.pi ** 2 + delta ** 2)
    return out


class Recorder:
    """Plant time and the grapple's swing from plumb about the passive axes (pitch less its plumb
    value, roll) at every control tick, and while the crane holds still."""

    def __init__(self):
        self.times, self.tilts, self.pitch, self.roll = [], [], [], []

    def __call__(self, plant: Plant) -> None:
        q = plant.joint_positions()
        self.times.append(plant.time)
        self.tilts.append(grapple_tilt(q))
        self.pitch.append(q["grapple_pitch"] - plumb_passive(q)["grapple_pitch"])
        self.roll.append(q["grapple_roll"])


def measured_move(plant: Plant, planner: MotionPlanner, action: str, current, hold_s: float,
                  **request) -> tuple[np.ndarray, dict[str, float]]:
    """Run one planned move, then hold the crane still for hold_s; the last setpoint and the
    move's swing figures."""
    rec = Recorder()
    last = execute(plant, planner, planner.plan(action, current, **request), current, observe=rec)
    ended = plant.time
    for _ in range(int(round(hold_s / 0.02))):
        plant.step(max(1, int(round(0.02 / plant.dt))))
        rec(plant)
    return last, swing_figures(rec.times, rec.tilts, rec.pitch, rec.roll, ended)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--loads", type=int, default=4)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--hold", type=float, default=6.0, help="s the crane holds still after each move")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a trajectory setting")
    args = ap.parse_args(argv)
    if args.loads < 1 or args.hold <= 0:
        ap.error(f"--loads must be at least 1 and --hold positive, got {args.loads}, {args.hold}")
    overrides = parse_overrides(args.set)
    if set(overrides) - {"trajectory"}:
        ap.error(f"--set: only trajectory settings, got {sorted(overrides)}")
    planner = MotionPlanner(Settings(**overrides.get("trajectory", {})))
    rng = random.Random(args.seed)
    loads = ground_loads(args.loads, rng, pairs=False)
    plant = Plant(PlantSettings(seed=0), CameraSettings(crane_rate_hz=0, grapple_rate_hz=0))
    rows: list[tuple[str, dict[str, float]]] = []
    try:
        plant.reset(Scene("swing", tuple(log for load in loads for log in load)), 0)
        plant.step(int(1.0 / plant.dt))
        enc = plant.encoder_joints()
        current = np.array([enc[j] for j in JOINTS])
        current, _ = measured_move(plant, planner, "home", current, 1.0)
        last, fig = measured_move(plant, planner, "look", current, args.hold, yaw=1.0)
        rows.append(("empty look", fig))
        current, fig = measured_move(plant, planner, "look", last, args.hold, yaw=0.0)
        rows.append(("empty look back", fig))
        for k, (log,) in enumerate(loads):
            lying = {s.id: s for s in plant.logs()}[log.id]
            top = lying.position[2] + lying.diameter / 2
            try:
                last, fig = measured_move(plant, planner, "grasp", current, 1.0,
                                          point=(*lying.position[:2], top), yaw=lying.rpy[2])
            except RefusedError as exc:
                print(f"load {k}: grasp refused: {exc}")
                continue
            held = plant.grapple_truth().count
            if not held:
                print(f"load {k}: missed")
                current = execute(plant, planner, planner.plan("release", last), last)
                continue
            last, fig = measured_move(plant, planner, "face", last, args.hold)
            rows.append((f"load {k} face", fig))
            drop = next_drop(k, log.id, log.diameter, 1, 0.35)
            last, fig = measured_move(plant, planner, "unload", last, args.hold, point=drop.point, yaw=drop.yaw)
            rows.append((f"load {k} transfer+lower", fig))
            print(f"load {k}: held {held}, over the bunk {plant.grapple_truth().count}", flush=True)
            current = execute(plant, planner, planner.plan("release", last), last)
            plant.step(int(2.0 / plant.dt))
    finally:
        plant.close()
    shaper = planner.settings.swing_shaper
    print(f"\nshaper {shaper!r}, hold {args.hold} s, seed {args.seed}")
    print(f"{'move':24s} {'peak deg':>9s} {'at end':>7s} {'after':>7s} {'period s':>9s} {'damping':>8s}")
    for name, f in rows:
        print(f"{name:24s} {f['peak']:9.2f} {f['at_end']:7.2f} {f['residual']:7.2f} {f['period']:9.2f} {f['damping']:8.3f}")
    loaded = [f for name, f in rows if name.startswith("load")]
    if loaded:
        print(f"loaded moves: median peak {np.median([f['peak'] for f in loaded]):.2f} deg, "
              f"median after {np.median([f['residual'] for f in loaded]):.2f} deg, "
              f"median period {np.nanmedian([f['period'] for f in loaded]):.2f} s")


if __name__ == "__main__":
    main()
