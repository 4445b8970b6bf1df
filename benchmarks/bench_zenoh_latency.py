"""One-way Zenoh latency between two processes through the service runtime, p50/p99, with loss.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_zenoh_latency.py [--count 300] [--rate 30] [--no-shm]

A source process (this one) and a sink process (this script with --sink) are both runtime
`Service`s on one host. The source encodes a message once, then before each put writes
CLOCK_MONOTONIC (time.monotonic_ns, one clock for every process on a Linux host; perf_counter is
not comparable across processes) into its header stamp in place and hands the same bytearray to
`Publisher.put_raw` (no extra copy: Zenoh moves payloads over 3 KB through shared memory). The sink
subscribes with `inline=True, raw=True`, so the figure is put() -> the handler holding the payload
bytes, including the runtime's copy out of shared memory. Floors (issue 2): p50 <= 3 ms for the
1280x720 RGB-D frame, <= 0.3 ms for the 100-byte message, no loss at 30 Hz.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import struct
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from runtime import Service  # noqa: E402
from schemas import codec, keys  # noqa: E402

STAMP = struct.Struct("<iI")   # header.stamp right after the 4-byte CDR encapsulation header


def rgbd_frame(seed: int = 0, t: float = 0.0):
    """A 1280x720 RGB-D frame that compresses like a camera's: a rendered log pile, 1 % depth
    noise, shaded colour with sensor noise (rgb8 2.76 MB + 32FC1 3.69 MB)."""
    from cameras import Cylinders, look_down_pose, render_depth, zed2i
    rng = np.random.default_rng(seed)
    n = 20
    logs = Cylinders.from_rpy(
        np.c_[5 + rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), rng.uniform(0.1, 0.6, n)],
        np.c_[np.zeros(n), rng.uniform(-0.2, 0.2, n), rng.uniform(-np.pi, np.pi, n)],
        rng.uniform(2.0, 4.0, n), rng.uniform(0.15, 0.4, n))
    camera = zed2i(1280, 720)
    position, rotation = look_down_pose([5, 0, 0], rng.uniform(3.5, 4.5), rng.uniform(-1, 1))
    depth = render_depth(camera, position, rotation, logs).astype(np.float32)
    depth *= 1 + rng.normal(0, 0.01, depth.shape).astype(np.float32)
    shade = np.clip((6 - np.nan_to_num(depth, nan=6)) * 50, 0, 255)
    rgb = np.clip(shade[..., None] * np.array([0.8, 0.6, 0.4]) + rng.normal(0, 6, (720, 1280, 3)), 0, 255)
    Frame = codec.msgtype("loader_msgs/msg/RgbdFrame")
    return Frame(header=codec.header(t, "crane_camera"),
                 rgb=codec.image_from_array(rgb.astype(np.uint8), "rgb8", t, "crane_camera"),
                 depth=codec.image_from_array(depth, "32FC1", t, "crane_camera"),
                 info=codec.camera_info(1280, 720, camera.fx, camera.fy, camera.cx, camera.cy, t, "crane_camera"))


def small_message(size: int = 100):
    """A loader_msgs/CycleCommand padded to `size` bytes of CDR."""
    Command = codec.msgtype("loader_msgs/msg/CycleCommand")
    base = len(codec.encode(Command(header=codec.header(0.0), command="", cycle=0)))
    return Command(header=codec.header(0.0), command="x" * (size - base), cycle=0)


def stamp_now(buffer: bytearray) -> None:
    ns = time.monotonic_ns()
    STAMP.pack_into(buffer, 4, ns // 1_000_000_000, ns % 1_000_000_000)


def bench_config(shm: bool) -> Path:
    """config/sim.toml on the wall clock, shared memory on or off."""
    text = (ROOT / "config" / "sim.toml").read_text().replace('source = "sim"', 'source = "wall"')
    text = text.rstrip("\n") + f"\n\n[zenoh]\nshared_memory = {str(shm).lower()}\n"   # sim.toml has no [zenoh]
    path = Path(tempfile.mkdtemp(prefix="bench-zenoh-")) / "bench.toml"
    path.write_text(text)
    return path


def run_sink(config: str, result_path: str) -> None:
    svc = Service("bench_sink", argv=["--config", config, "--log-level", "warning"])
    latencies: dict[str, list[int]] = {"crane_camera": [], "cycle_command": []}

    def handler(name):
        samples = latencies[name]

        def on_payload(payload, _expr):
            received = time.monotonic_ns()
            sec, nanosec = STAMP.unpack_from(payload, 4)
            samples.append(received - (sec * 1_000_000_000 + nanosec))
        return on_payload

    for name in latencies:
        svc.subscribe(name, handler(name), raw=True, inline=True)
    try:
        svc.run()
    finally:
        Path(result_path).write_text(json.dumps(latencies))


def wait_alive(svc: Service, name: str, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if any(r.ok is not None for r in svc.session.liveliness().get(f"loader/alive/{name}", timeout=0.5)):
            return
        time.sleep(0.1)
    raise TimeoutError(f"{name} not live")


def send(svc: Service, name: str, buffer: bytearray, count: int, rate: float) -> None:
    from tqdm import tqdm
    pub = svc.publisher(name)
    deadline = time.monotonic() + 10
    while not pub._pub.matching_status.matching and time.monotonic() < deadline:
        time.sleep(0.01)
    for _ in range(5):                 # warm the route (and the shared-memory pool)
        stamp_now(buffer)
        pub.put_raw(buffer)
        time.sleep(1 / rate)
    next_t = time.monotonic()
    for _ in tqdm(range(count), desc=f"{name} {len(buffer) / 1e6:.4g} MB @ {rate:g} Hz", leave=False,
                  disable=not sys.stderr.isatty()):
        next_t += 1 / rate
        time.sleep(max(0.0, next_t - time.monotonic()))
        stamp_now(buffer)
        pub.put_raw(buffer)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=300, help="messages per size")
    ap.add_argument("--rate", type=float, default=30.0, help="Hz")
    ap.add_argument("--no-shm", action="store_true", help="shared memory off, for comparison")
    ap.add_argument("--sink", nargs=2, metavar=("CONFIG", "RESULT"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.sink:
        return run_sink(*args.sink)

    os.environ["LOADER_ZENOH_NAMESPACE"] = f"bench-{uuid.uuid4().hex[:8]}"
    config = bench_config(shm=not args.no_shm)
    result_path = config.with_name("latencies.json")
    frame = codec.encode(rgbd_frame()).obj      # the bytearray behind the view
    small = codec.encode(small_message()).obj
    sink = subprocess.Popen([sys.executable, __file__, "--sink", str(config), str(result_path)],
                            env=dict(os.environ, PYTHONPATH=str(ROOT)))
    svc = Service("bench_source", argv=["--config", str(config), "--log-level", "warning"])
    try:
        wait_alive(svc, "bench_sink")
        send(svc, "crane_camera", frame, args.count, args.rate)
        send(svc, "cycle_command", small, args.count, args.rate)
        time.sleep(1.0)
    finally:
        svc.close()
        sink.send_signal(signal.SIGTERM)
        sink.wait(timeout=30)
    latencies = json.loads(result_path.read_text())
    shm = "off" if args.no_shm else "on"
    print(f"one-way latency, source -> sink process, CLOCK_MONOTONIC, shared memory {shm}, "
          f"{args.count} messages at {args.rate:g} Hz each (+5 warm-up); host load average "
          f"{os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    floors = {"crane_camera": 3.0, "cycle_command": 0.3}
    for name, payload in (("crane_camera", frame), ("cycle_command", small)):
        samples = np.array(latencies[name], dtype=float) / 1e6
        lost = args.count + 5 - len(samples)
        p50, p99 = np.percentile(samples, [50, 99]) if len(samples) else (np.nan, np.nan)
        verdict = "meets" if p50 <= floors[name] and lost == 0 else "MISSES"
        print(f"  {keys.lookup(name).msgtype:28s} {len(payload):>9,d} B  p50 {p50:7.3f} ms  p99 {p99:7.3f} ms"
              f"  max {samples.max():7.3f} ms  lost {lost}  ({verdict} floor p50 <= {floors[name]} ms, no loss)")


if __name__ == "__main__":
    main()
