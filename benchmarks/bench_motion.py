"""Motion planning figures: IK, ruckig timing, collision checks, OMPL planning, phase planning.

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
from services.trajectory.timing import time_path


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

    b = desc.BUNK
    near = planner.ik((b.centre[0] + 1.7, b.centre[1] - 1.6, 2.0), 0.0, 0.0, "a")
    far = planner.ik((b.centre[0] + 2.5, b.centre[1] + 1.8, 1.8), 0.0, 0.0, "b")
    rrt = [timed(plan_path, planner.loaded, near, far)[1] for _ in range(20)]
    report("OMPL RRTConnect across the bunk", rrt)


if __name__ == "__main__":
    main()
