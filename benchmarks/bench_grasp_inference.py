"""Batch-1 CPU inference time of each grasp network (2 threads), with its multiply-adds.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_grasp_inference.py [--repeats 50]

Floor: 15 ms per image for ours. Also times the whole service step (normalise, network,
post-processing) with the shipped weights when present.
"""
from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

from models.grasp.dataset import make_sample, normalise_depth
from models.grasp.inference import NETWORKS, WEIGHTS_DIR, build_network, load_network, maps_for, post_process
from models.grasp.summary import count_macs, parameter_count


def timed(fns, repeats: int) -> list[np.ndarray]:
    """Milliseconds per call of each function, calls interleaved so load changes hit all alike."""
    for fn in fns:
        for _ in range(3):
            fn()
    ts = [[] for _ in fns]
    for _ in range(repeats):
        for k, fn in enumerate(fns):
            t0 = time.perf_counter()
            fn()
            ts[k].append(time.perf_counter() - t0)
    return [np.array(t) * 1e3 for t in ts]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=50)
    args = ap.parse_args()
    torch.set_num_threads(2)
    depth = make_sample(np.random.default_rng(0)).depth
    x = torch.from_numpy(normalise_depth(depth))[None, None]
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, batch 1, 300x300, "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    for name in NETWORKS:
        model = build_network(name).eval()
        macs = sum(count_macs(model).values())
        model_cl = build_network(name).eval().to(memory_format=torch.channels_last)
        x_cl = x.contiguous(memory_format=torch.channels_last)
        with torch.no_grad():
            plain, cl = timed([lambda: model(x), lambda: model_cl(x_cl)], args.repeats)
        print(f"{name:7s} {parameter_count(model):>7,} params  {macs / 1e9:.3f} G multiply-adds "
              f"({2 * macs / 1e9:.2f} GFLOPs)  p50 {np.median(plain):6.1f} ms (p90 {np.percentile(plain, 90):6.1f})  "
              f"channels_last p50 {np.median(cl):6.1f} ms")
    weights = WEIGHTS_DIR / "ours.pt"
    if weights.exists():
        model = load_network(weights, channels_last=True)
        (total,) = timed([lambda: post_process(*maps_for(model, normalise_depth(depth)))], args.repeats)
        print(f"service step with {weights.name}, channels_last (normalise + network + post-process): "
              f"p50 {np.median(total):.1f} ms")


if __name__ == "__main__":
    main()
