"""Batch-1 CPU inference time of each grasp network (2 threads), with its multiply-adds.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_grasp_inference.py [--repeats 50]

Floor: 15 ms per image for ours. Also times the whole service step (normalise, network,
post-processing) with the shipped weights when present.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from models.grasp.dataset import make_sample, normalise_depth
from models.grasp.inference import NETWORKS, WEIGHTS_DIR, build_network, load_network, post_process
from models.grasp.summary import count_macs, parameter_count


def timed(fn, repeats: int) -> np.ndarray:
    for _ in range(5):
        fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return np.array(ts) * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=50)
    args = ap.parse_args()
    torch.set_num_threads(2)
    depth = make_sample(np.random.default_rng(0)).depth
    x = torch.from_numpy(normalise_depth(depth))[None, None]
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, batch 1, 300x300")
    for name in NETWORKS:
        model = build_network(name).eval()
        macs = sum(count_macs(model).values())
        with torch.no_grad():
            plain = timed(lambda: model(x), args.repeats)
            model_cl = model.to(memory_format=torch.channels_last)
            x_cl = x.contiguous(memory_format=torch.channels_last)
            cl = timed(lambda: model_cl(x_cl), args.repeats)
        print(f"{name:7s} {parameter_count(model):>7,} params  {macs / 1e9:.3f} G multiply-adds "
              f"({2 * macs / 1e9:.2f} GFLOPs)  p50 {np.median(plain):6.1f} ms (p90 {np.percentile(plain, 90):6.1f})  "
              f"channels_last p50 {np.median(cl):6.1f} ms")
    weights = WEIGHTS_DIR / "ours.pt"
    if weights.exists():
        model = load_network(weights)

        def step():
            inp = torch.from_numpy(normalise_depth(depth))[None, None]
            with torch.no_grad():
                q, c, s = (o[0, 0].numpy() for o in model(inp))
            return post_process(q, c, s)

        total = timed(step, args.repeats)
        print(f"service step with {weights.name} (normalise + network + post-process): "
              f"p50 {np.median(total):.1f} ms (floor 15 ms for the network)")


if __name__ == "__main__":
    main()
