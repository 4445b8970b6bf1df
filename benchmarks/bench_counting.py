"""Counting latency per frame (floor 100 ms): python -m benchmarks.bench_counting

1. In-process: the pipeline (U-Net + both branches on the frame and its mirror) with the shipped
   weights on the held-out sample frames, 1 torch thread as the service runs.
2. Through the service: a real `python -m services.counting` process over Zenoh, frame published
   -> GrappleState received (decode, inference, encode and both Zenoh hops).
Prints medians and 90th percentiles.
"""
from __future__ import annotations

import os
import queue
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from models.counting.pipeline import WEIGHTS_DIR, CountingPipeline

ROOT = Path(__file__).resolve().parent.parent


def percentile(values, q):
    return float(np.percentile(values, q))


def in_process(samples, repeats: int = 60) -> list[float]:
    torch.set_num_threads(1)
    pipe = CountingPipeline.load()
    n = len(samples["count"])
    for i in range(5):
        pipe.estimate(samples["rgb"][i % n], samples["depth"][i % n])
    times = []
    for i in range(repeats):
        start = time.perf_counter()
        pipe.estimate(samples["rgb"][i % n], samples["depth"][i % n])
        times.append((time.perf_counter() - start) * 1e3)
    return times


def through_service(samples, repeats: int = 60) -> list[float]:
    import uuid

    from tests import procs
    from tests.test_counting_service import rgbd_frame

    os.environ["LOADER_ZENOH_NAMESPACE"] = f"bench-{uuid.uuid4().hex[:8]}"
    config = Path(tempfile.mkdtemp()) / "wall.toml"
    config.write_text((ROOT / "config" / "sim.toml").read_text().replace('source = "sim"', 'source = "wall"'))
    os.environ["LOADER_CONFIG"] = str(config)
    z = procs.session()
    times = []
    try:
        _, inbox = procs.typed_sub(z, "grapple_state")
        send = procs.typed_pub(z, "grapple_camera")
        n = len(samples["count"])
        with procs.running("services.counting", zsession=z, timeout=60):
            for i in range(repeats + 5):
                msg = rgbd_frame(samples["rgb"][i % n], samples["depth"][i % n], float(i))
                start = time.perf_counter()
                send(msg)
                try:
                    inbox.get(timeout=5)
                except queue.Empty:
                    raise RuntimeError("the counting service did not answer within 5 s") from None
                if i >= 5:
                    times.append((time.perf_counter() - start) * 1e3)
    finally:
        z.close()
    return times


def report(name, times):
    print(f"{name}: median {statistics.median(times):.1f} ms, p90 {percentile(times, 90):.1f} ms, "
          f"n={len(times)} (floor 100 ms)")


def main():
    samples = dict(np.load(WEIGHTS_DIR.parent / "samples.npz"))
    report("pipeline in-process, 1 thread", in_process(samples))
    report("service round trip over Zenoh", through_service(samples))


if __name__ == "__main__":
    main()
