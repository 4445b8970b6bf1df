"""Virtual rendering service, pure function: one view of a 20-log pile at 300x300 (floor 10 ms).

    PYTHONPATH=. .venv/bin/python benchmarks/bench_rendering.py [--logs 20] [--repeats 100]

Times services.rendering's render_views (shortened cylinders, cuboid, camera yaw, Algorithm 1
with its renders and Canny tests), not the renderer alone; prints medians, p90 and renders/view.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from services.rendering.settings import Settings
from services.rendering.virtual_view import render_views, virtual_logs


def pile(rng: np.random.Generator, n: int):
    """n logs 1.5-3.5 m long, 0.15-0.3 m thick, in a 3 m x 3 m area (Algorithm 1 must raise)."""
    return virtual_logs(np.c_[5 + rng.uniform(-1.5, 1.5, n), rng.uniform(-1.5, 1.5, n), rng.uniform(0.1, 0.6, n)],
                        np.c_[np.zeros(n), rng.uniform(-0.15, 0.15, n), rng.uniform(-0.6, 0.6, n)],
                        rng.uniform(1.5, 3.5, n), rng.uniform(0.15, 0.3, n), 0.22, 0.10, 0.2)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=100)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    piles = [pile(rng, args.logs) for _ in range(10)]
    settings = Settings()
    render_views(piles[0], settings)   # warm the ray cache
    times, renders, heights = [], [], []
    for k in range(args.repeats):
        t0 = time.perf_counter()
        view = render_views(piles[k % len(piles)], settings)[0]
        times.append(time.perf_counter() - t0)
        renders.append(view.renders)
        heights.append(view.height)
    ms = np.array(times) * 1e3
    print(f"render_views, {args.logs} logs, 300x300, one view: median {np.median(ms):.2f} ms, "
          f"p90 {np.percentile(ms, 90):.2f} ms (floor 10 ms); renders per view: mean "
          f"{np.mean(renders):.2f}; camera height above the cuboid: median {np.median(heights):.1f} m")


if __name__ == "__main__":
    main()
