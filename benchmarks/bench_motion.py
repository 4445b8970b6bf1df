"""Motion planning figures: IK, ruckig timing, collision checks, OMPL planning, phase planning, and
the two parameterisations (ruckig, toppra) compared on the same paths.

    PYTHONPATH=. python benchmarks/bench_motion.py [--n 300]

Prints medians (and p90) per call on this machine; targets are random reachable grasp points in
the working area (crane.description.WORKING_AREA_*).
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from crane import description as desc
from crane.kinematics import UnreachableError, solve_grasp_ik
from services.trajectory.motions import MotionPlanner, RefusedError
from services.trajectory.planner import plan_path
from services.trajectory.settings import Settings
from services.trajectory.timing import OptimalPath, time_path, time_path_optimal


def timed(fn, *args):
    t = time.perf_counter()
    out = fn(*args)
    return out, (time.perf_counter() - t) * 1e3


def report(name, ms):
    ms = np.asarray(ms)
    print(f"{name:34s} median {np.median(ms):8.3f} ms   p90 {np.percentile(ms, 90):8.3f} ms   n={len(ms)}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    planner = MotionPlanner(Settings())
    targets = []
    for _ in range(args.n):
        r = rng.uniform(*desc.WORKING_AREA_RADIUS)
        b = rng.uniform(*desc.WORKING_AREA_BEARING)
        targets.append(((r * np.cos(b), r * np.sin(b), rng.uniform(0.1, 0.6)), rng.uniform(-np.pi, np.pi)))

    ik_ms, ok = [], 0
    for p, yaw in targets:
        try:
            _, ms = timed(solve_grasp_ik, p, yaw)
            ik_ms.append(ms)
            ok += 1
        except UnreachableError:
            pass
    report("IK (grasp point + yaw)", ik_ms)
    print(f"{'':34s} solved {ok}/{len(targets)}")

    configs = [planner.ik((p[0], p[1], p[2] + 1.2), y, 0.0, "t") for p, y in targets[:100]]
    rk_ms = []
    for a, b in zip(configs[:-1], configs[1:]):
        _, ms = timed(time_path, np.stack([a, b]), planner.limits)
        rk_ms.append(ms)
    report("ruckig timing, one segment", rk_ms)

    coll_ms = [timed(planner.loaded.is_valid, q)[1] for q in configs]
    report("collision check (loaded model)", coll_ms)

    plan_ms, durations, refused = [], [], 0
    for p, yaw in targets[:60]:
        try:
            steps, ms = timed(planner.grasp, planner.home_joints, p, yaw)
            lifted = steps[-1].end
            more, ms2 = timed(planner.unload, lifted)
            plan_ms.append(ms + ms2)
            durations.append(sum((s.path.duration if s.path else 0.0) + s.wait_s for s in steps + more))
        except RefusedError:
            refused += 1
    report("plan grasp + unload (all phases)", plan_ms)
    print(f"{'':34s} refused {refused}/60; nominal cycle motion {np.mean(durations):.1f} s "
          f"(median {np.median(durations):.1f} s) of simulated time")

    compare_parameterisations(planner, targets[:60])

    b = desc.BUNK
    near = planner.ik((b.centre[0] + 1.7, b.centre[1] - 1.6, 2.0), 0.0, 0.0, "a")
    far = planner.ik((b.centre[0] + 2.5, b.centre[1] + 1.8, 1.8), 0.0, 0.0, "b")
    rrt = [timed(plan_path, planner.loaded, near, far)[1] for _ in range(20)]
    report("OMPL RRTConnect across the bunk", rrt)


GENTLE = ("press", "creep", "lift")


def compare_parameterisations(planner: MotionPlanner, targets) -> None:
    """The same planned paths (each grasp and unload step's waypoints) timed by ruckig and by
    toppra, each under the step's own limits: the duration ratio and the timing cost."""
    limits = {"press": planner.creep_limits, "creep": planner.creep_limits, "lift": planner.lift_limits,
              "transfer": planner.loaded_limits, "lower": planner.loaded_limits, "face": planner.loaded_limits}
    loaded = {"transfer", "lower", "face"}
    per_step, cycle_ruckig, cycle_toppra, ruckig_ms, toppra_ms, straight = {}, [], [], [], [], 0
    for p, yaw in targets:
        try:
            steps = planner.grasp(planner.home_joints, p, yaw)
            steps += planner.unload(steps[-1].end)
        except RefusedError:
            continue
        total_r = total_t = 0.0
        for step in steps:
            if step.path is None:
                continue
            lim = limits.get(step.phase, planner.limits)
            model = planner.loaded if step.phase in loaded else planner.free
            rk, ms_r = timed(time_path, step.path.waypoints, lim)
            if step.phase in GENTLE:   # the planner keeps ruckig there (motions.MotionPlanner.timed)
                tp, ms_t = rk, ms_r
            else:
                tp, ms_t = timed(time_path_optimal, step.path.waypoints, lim, model.is_valid)
            ruckig_ms.append(ms_r)
            toppra_ms.append(ms_t)
            straight += not isinstance(tp, OptimalPath)
            per_step.setdefault(step.phase, []).append(tp.duration / rk.duration if rk.duration else 1.0)
            total_r += rk.duration
            total_t += tp.duration
        cycle_ruckig.append(total_r)
        cycle_toppra.append(total_t)
    ratio = np.array(cycle_toppra) / np.array(cycle_ruckig)
    print(f"parameterisation, same paths: toppra / ruckig duration, median over {len(ratio)} grasp+unload "
          f"motions {np.median(ratio):.3f} (ruckig {np.median(cycle_ruckig):.1f} s, toppra "
          f"{np.median(cycle_toppra):.1f} s of motion)")
    for name, values in per_step.items():
        print(f"{'':4s}{name:14s} ratio median {np.median(values):.3f}  n={len(values)}")
    print(f"{'':4s}{straight} of {len(toppra_ms)} paths kept ruckig's timing (the press, creep and lift, or a "
          f"spline that left Table 4.2 or the collision-free space)")
    report("timing a step: ruckig", ruckig_ms)
    report("timing a step: toppra (+ checks)", toppra_ms)


if __name__ == "__main__":
    main()
