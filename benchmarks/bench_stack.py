"""Perception-to-grasp latency through the real stack, and mean cycle time in simulated seconds.

    PYTHONPATH=. python benchmarks/bench_stack.py latency [--frames 40] [--scene crossed_pair]
    PYTHONPATH=. python benchmarks/bench_stack.py cycle  [--seed 3] [--logs 3] [--speed 2]

latency: plant (real-time speed, so frames arrive as on the crane), CAN bridge (joint_states
for the camera pose), perception, clustering,
rendering (render_on_target) and grasp run as processes; for each grasp, the wall time from the
arrival on Zenoh of the camera frame behind it to the grasp's arrival. The frame is the one whose
stamp the latest `logs` message before the grasp carries (perception stamps logs with the frame's
stamp; rendering and grasp stamp with their own clock, so this assumes render + grasp take less
than a frame period, 200 ms, which the printed figures bear out when p90 is under ~400 ms). Prints p50/p90 (floor: p50 300 ms).
cycle: runs sim/main_job.py and prints its mean cycle time in simulated seconds.
"""
from __future__ import annotations

import argparse
import json
import sys
import threading
import time
import uuid
from pathlib import Path

import numpy as np

from runtime.launcher import Stack
from schemas import codec, keys
from sim.main_job import main as main_job
from sim.deployment import merge, namespace_env, parse_overrides, run_config

ROOT = Path(__file__).resolve().parent.parent


def latency(args) -> None:
    out = ROOT / "out" / "bench_stack"
    config = run_config(out / "latency.toml", merge({
        "plant": {"scene": args.scene, "speed": 1.0},
        "rendering": {"render_on_target": True},
    }, parse_overrides(args.set)))
    arrivals: dict[float, float] = {}
    latest_logs: list[float] = []
    latencies: list[float] = []
    lock = threading.Lock()
    with Stack(config=str(config), env=namespace_env(f"benchstack-{uuid.uuid4().hex[:6]}"),
               only=["plant", "can_bridge", "perception", "clustering", "rendering", "grasp"],
               log_dir=out / "logs", echo=lambda *_: None) as stack:
        zs = stack.session

        def on_frame(sample):
            # only the header is needed: decode it without the images
            msg = codec.decode(sample.payload.to_bytes(), keys.lookup("crane_camera").msgtype)
            with lock:
                arrivals[round(codec.seconds(msg.header.stamp), 6)] = time.perf_counter()

        def on_logs(sample):
            msg = codec.decode(sample.payload.to_bytes(), keys.lookup("logs").msgtype)
            if msg.logs:
                with lock:
                    latest_logs[:] = [round(codec.seconds(msg.header.stamp), 6)]

        def on_grasp(sample):
            now = time.perf_counter()
            with lock:
                sent = arrivals.get(latest_logs[0]) if latest_logs else None
                if sent is not None:
                    latencies.append((now - sent) * 1e3)

        subs = [zs.declare_subscriber(keys.lookup("crane_camera").expr, on_frame),
                zs.declare_subscriber(keys.lookup("logs").expr, on_logs),
                zs.declare_subscriber(keys.lookup("grasp").expr, on_grasp)]
        deadline = time.monotonic() + args.timeout_s
        while len(latencies) < args.frames and time.monotonic() < deadline:
            time.sleep(0.5)
        for s in subs:
            s.undeclare()
    if not latencies:
        print("no grasp followed a perceived frame: latency not measured")
        sys.exit(1)
    ms = np.array(latencies[2:] or latencies)   # the first frames include warm-up
    print(f"perception-to-grasp latency over {len(ms)} frames: p50 {np.median(ms):.0f} ms, "
          f"p90 {np.percentile(ms, 90):.0f} ms, max {ms.max():.0f} ms (floor p50 <= 300 ms)")
    (out / "latency.json").write_text(json.dumps({"p50_ms": float(np.median(ms)),
                                                  "p90_ms": float(np.percentile(ms, 90)),
                                                  "n": int(len(ms))}))


def cycle(args) -> None:
    out = ROOT / "out" / "bench_stack" / "cycle"
    main_job(["--seed", str(args.seed), "--logs", str(args.logs), "--speed", str(args.speed), "--out", str(out)]
             + [a for item in args.set for a in ("--set", item)])
    summary = json.loads((out / "summary.json").read_text())
    print(f"mean cycle time {summary['mean_cycle_time_sim_s']} s simulated over {summary['cycles']} "
          f"cycles ({summary['logs_loaded']} logs loaded, {summary['wall_time_s']} s wall)")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="what", required=True)
    lat = sub.add_parser("latency")
    lat.add_argument("--frames", type=int, default=40)
    lat.add_argument("--scene", default="crossed_pair")
    lat.add_argument("--timeout-s", type=float, default=300.0)
    cyc = sub.add_parser("cycle")
    cyc.add_argument("--seed", type=int, default=3)
    cyc.add_argument("--logs", type=int, default=3)
    cyc.add_argument("--speed", type=float, default=2.0, help="plant speed")
    for p in (lat, cyc):
        p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                       help="override a setting of config/sim.toml (repeatable)")
    args = ap.parse_args(argv)
    latency(args) if args.what == "latency" else cycle(args)


if __name__ == "__main__":
    main()
