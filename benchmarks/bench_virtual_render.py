"""Median time to render a pile of 20 logs at 300x300 with cameras.virtual (floor: 10 ms).

    PYTHONPATH=. .venv/bin/python benchmarks/bench_virtual_render.py [--logs 20] [--repeats 200]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from cameras import Cylinders, d435_depth, look_down_pose, render_depth


def pile(rng: np.random.Generator, n: int) -> Cylinders:
    """n logs 2-4 m long, 0.15-0.4 m thick, jumbled in a 2 m x 2 m area."""
    return Cylinders.from_rpy(
        np.c_[5 + rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), rng.uniform(0.1, 0.6, n)],
        np.c_[np.zeros(n), rng.uniform(-0.2, 0.2, n), rng.uniform(-np.pi, np.pi, n)],
        rng.uniform(2.0, 4.0, n), rng.uniform(0.15, 0.4, n))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=200)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    cam = d435_depth(300, 300)
    scenes = [(pile(rng, args.logs), *look_down_pose([5, 0, 0], rng.uniform(3, 5), rng.uniform(-3, 3)))
              for _ in range(20)]
    for logs, pos, rot in scenes:  # warm the ray cache
        render_depth(cam, pos, rot, logs)
    times = {"ground": [], "no ground": []}
    for k in range(args.repeats):
        logs, pos, rot = scenes[k % len(scenes)]
        for label, ground in (("ground", True), ("no ground", False)):
            t0 = time.perf_counter()
            render_depth(cam, pos, rot, logs, ground=ground)
            times[label].append(time.perf_counter() - t0)
    for label, ts in times.items():
        ms = np.array(ts) * 1e3
        print(f"{args.logs} logs 300x300 ({label}): median {np.median(ms):.2f} ms, "
              f"p90 {np.percentile(ms, 90):.2f} ms  (floor 10 ms)")


if __name__ == "__main__":
    main()
