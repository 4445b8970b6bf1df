"""What the ROS 2 bridge adds to a message's way: p50 per 100-byte message and per 6.4 MB frame.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_ros2_bridge.py [--small 400] [--frames 60]

The bridge runs as its process (services.ros2_bridge). This process puts on our key from one Zenoh
session and hears each sample twice, in two more sessions like any other process's: on our key
(one hop) and as the ROS 2 topic the bridge puts (two hops and the bridge). The first 8 bytes
of each payload number it; perf_counter times both arrivals in this process. "Added" is, per
sample, the ROS 2 arrival minus the direct arrival: the bridge's hop and its work. Floors (issue
18): p50 <= 1 ms for 100 B, <= 5 ms for 6.4 MB (a 1280x720 RGB-D frame).
"""
from __future__ import annotations

import argparse
import struct
import threading
import time
import uuid
from pathlib import Path

import numpy as np

from runtime import config as cfg
from runtime.launcher import Stack
from runtime.session import declare_key_publisher, open_session
from schemas import keys
from services.ros2_bridge import rmw
from sim.deployment import namespace_env, run_config

ROOT = Path(__file__).resolve().parent.parent
SEQ = struct.Struct("<Q")


def measure(put_session, listeners, key: keys.Key, size: int, count: int, rate_hz: float) -> dict:
    direct: dict[int, float] = {}
    bridged: dict[int, float] = {}
    lock = threading.Lock()

    def arrival(book):
        def on_sample(sample):
            now = time.perf_counter()
            seq = SEQ.unpack(sample.payload.to_bytes()[:8])[0] if len(sample.payload) >= 8 else -1
            with lock:
                book.setdefault(seq, now)
        return on_sample

    ros_key = rmw.data_key(0, rmw.topic_name(key), key.msgtype)
    # one session each: a session's callbacks run one after another, and a 6.4 MB copy in one
    # would delay the other's time stamp
    subs = [listeners[0].declare_subscriber(key.expr, arrival(direct)),
            listeners[1].declare_subscriber(ros_key, arrival(bridged))]
    pub = declare_key_publisher(put_session, key)
    deadline = time.monotonic() + 10
    while not pub.matching_status.matching and time.monotonic() < deadline:
        time.sleep(0.05)
    payload = bytearray(np.random.default_rng(0).integers(0, 255, size, dtype=np.uint8).tobytes())
    for seq in range(count):
        SEQ.pack_into(payload, 0, seq)
        pub.put(bytes(payload))
        time.sleep(1.0 / rate_hz)
    time.sleep(1.0)
    for sub in subs:
        sub.undeclare()
    pub.undeclare()
    both = sorted(set(direct) & set(bridged) - {-1})
    added = np.array([bridged[s] - direct[s] for s in both[5:]]) * 1e3   # the first few warm up
    return {"key": key.name, "bytes": size, "sent": count, "direct": len(direct), "bridged": len(bridged),
            "p50_ms": float(np.median(added)), "p90_ms": float(np.percentile(added, 90))}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--small", type=int, default=400, help="100-byte messages (at 100 Hz)")
    ap.add_argument("--frames", type=int, default=60, help="6.4 MB frames (at 5 Hz)")
    args = ap.parse_args(argv)
    out = ROOT / "out" / "bench_ros2_bridge"
    config = run_config(out / "ros2.toml", {"clock": {"source": "wall"}})
    env = namespace_env(f"benchros2-{uuid.uuid4().hex[:6]}")
    with Stack(config=str(config), env=env, profiles=["ros2"], only=["ros2_bridge"], log_dir=out / "logs",
               echo=lambda *_: None) as stack:
        settings = cfg.zenoh_settings(cfg.load_file(str(config)), "bench", env)
        listeners = [open_session(settings), open_session(settings)]
        try:
            time.sleep(1.0)
            rows = [measure(stack.session, listeners, keys.lookup("grasp"), 100, args.small, 100.0),
                    measure(stack.session, listeners, keys.lookup("crane_camera"), 1280 * 720 * 7, args.frames, 5.0)]
        finally:
            for listener in listeners:
                listener.close()
    floors = {100: 1.0, 1280 * 720 * 7: 5.0}
    print(f"{'key':<14} {'bytes':>9} {'sent':>5} {'direct':>6} {'bridged':>7} {'added p50':>10} {'p90':>8}  floor")
    for r in rows:
        floor = floors[r["bytes"]]
        print(f"{r['key']:<14} {r['bytes']:>9} {r['sent']:>5} {r['direct']:>6} {r['bridged']:>7} "
              f"{r['p50_ms']:>8.3f}ms {r['p90_ms']:>6.3f}ms  <= {floor} ms {'pass' if r['p50_ms'] <= floor else 'FAIL'}")


if __name__ == "__main__":
    main()
