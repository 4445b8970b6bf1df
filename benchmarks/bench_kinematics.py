"""FK and IK time per call (medians over repeated batches): python -m benchmarks.bench_kinematics"""
import math
import statistics
import time

import numpy as np

from crane import description as desc
from crane.kinematics import CraneModel, UnreachableError, dh_forward, solve_ik


def per_call_us(fn, args, repeats=7):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        for a in args:
            fn(a)
        times.append((time.perf_counter() - start) / len(args) * 1e6)
    return statistics.median(times)


def main():
    rng = np.random.default_rng(0)
    model = CraneModel()
    configs = [{n: rng.uniform(*desc.JOINT_LIMITS[n]) for n in desc.ACTUATED_JOINTS}
               for _ in range(2000)]
    targets = []
    while len(targets) < 500:
        r, b = rng.uniform(2.5, 6.5), rng.uniform(-1.4, 1.4)
        targets.append((r * math.cos(b), r * math.sin(b), rng.uniform(0.2, 2.0)))
    solved = 0
    for t in targets:
        try:
            solve_ik(t, 0.0)
            solved += 1
        except UnreachableError:
            pass

    def ik(t):
        try:
            solve_ik(t, 0.3)
        except UnreachableError:
            pass

    print(f"pinocchio FK (rotator frame): {per_call_us(lambda j: model.frame_pose(j, 'rotator_link'), configs):.2f} us/call")
    print(f"direct DH FK (7 frames):      {per_call_us(dh_forward, configs):.2f} us/call")
    print(f"camera pose from slew:        {per_call_us(model.camera_pose, configs):.2f} us/call")
    print(f"position IK (rotator flange): {per_call_us(ik, targets):.2f} us/call; "
          f"solved {solved}/{len(targets)} random targets r 2.5-6.5 m, bearing +-1.4 rad, z 0.2-2 m")


if __name__ == "__main__":
    main()
