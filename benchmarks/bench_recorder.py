"""Recorder throughput: 1280x720 RGB-D frames (~6.45 MB) into MCAP, zero drops, counted in the file.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_recorder.py [--rate 15] [--duration 60]
    PYTHONPATH=. .venv/bin/python benchmarks/bench_recorder.py --rates 15 20 25 30 --duration 20
    ... [--compression zstd|lz4|none] [--level 1] [--directory data/bench_recorder] [--keep]

The recorder runs as its own process (python -m services.recorder); this process publishes frames
on loader/camera/crane/rgbd through the runtime at a fixed rate, then stops the recorder with
SIGTERM and counts the messages in the files it wrote with the `mcap` reader. Per rate it prints
what was sent and recorded, the recorder's CPU (of one core), payload and disk throughput, and the
compression ratio. Floor (issue 2): 15 Hz for 60 s with zero dropped messages.
"""
from __future__ import annotations

import argparse
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

from mcap.reader import make_reader

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_zenoh_latency import rgbd_frame, stamp_now, wait_alive  # noqa: E402
from runtime import Service  # noqa: E402
from schemas import codec  # noqa: E402

CLOCK_TICKS = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS   # utime + stime


def recorder_config(compression: str, level: int) -> Path:
    """config/sim.toml on the wall clock with this compression in [recorder]."""
    text = (ROOT / "config" / "sim.toml").read_text().replace('source = "sim"', 'source = "wall"')
    text = re.sub(r"(?ms)^\[recorder\]\n.*?(?=^\[|\Z)", "", text)
    path = Path(tempfile.mkdtemp(prefix="bench-recorder-")) / "bench.toml"
    path.write_text(text + f'\n[recorder]\ncompression = "{compression}"\ncompression_level = {level}\n')
    return path


def count_in_files(directory: Path) -> tuple[int, int]:
    """(messages, file bytes), reading every message back."""
    messages = size = 0
    for file in sorted(directory.glob("*.mcap")):
        size += file.stat().st_size
        with open(file, "rb") as fh:
            messages += sum(1 for _ in make_reader(fh).iter_messages(log_time_order=False))
    return messages, size


def one_rate(svc: Service, frames: list[bytearray], rate: float, duration: float, config: Path,
             directory: Path) -> dict:
    from tqdm import tqdm
    shutil.rmtree(directory, ignore_errors=True)
    recorder = subprocess.Popen(
        [sys.executable, "-m", "services.recorder", "--config", str(config), "--directory", str(directory),
         "--log-level", "warning"], cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    try:
        wait_alive(svc, "recorder")
        pub = svc.publisher("crane_camera")
        while not pub._pub.matching_status.matching:
            time.sleep(0.01)
        cpu0 = cpu_seconds(recorder.pid)
        count = int(rate * duration)
        started = next_t = time.monotonic()
        late = 0
        for i in tqdm(range(count), desc=f"{rate:g} Hz", leave=False, disable=not sys.stderr.isatty()):
            next_t += 1 / rate
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                late += 1
            frame = frames[i % len(frames)]
            stamp_now(frame)
            pub.put_raw(frame)
        sent_for = time.monotonic() - started
        # let the writer drain (until every frame is written or dropped, or nothing moves for
        # 5 s: a frame lost before the recorder saw it never shows up), then SIGTERM
        progress, moved = -1, time.monotonic()
        while time.monotonic() - moved < 5:
            replies = svc.query("health", service="recorder")
            detail = dict(x.split("=", 1) for x in replies[0].detail.split()) if replies else {}
            done = int(detail["written"]) + int(detail["dropped"]) if detail else 0
            if done >= count:
                break
            if done != progress:
                progress, moved = done, time.monotonic()
            time.sleep(0.2)
        drained_for = time.monotonic() - started
        cpu = cpu_seconds(recorder.pid) - cpu0
    finally:
        recorder.send_signal(signal.SIGTERM)
        recorder.wait(timeout=120)
    recorded, size = count_in_files(directory)
    raw = count * len(frames[0])
    return dict(rate=rate, sent=count, recorded=recorded, dropped=int(detail.get("dropped", -1)),
                late=late, sent_s=sent_for, drain_s=drained_for - sent_for, cpu=cpu / drained_for,
                raw_mb_s=raw / sent_for / 1e6, disk_mb_s=size / sent_for / 1e6, ratio=raw / max(size, 1),
                files=len(list(directory.glob("*.mcap"))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=15.0)
    ap.add_argument("--rates", type=float, nargs="+", help="several rates, one run each")
    ap.add_argument("--duration", type=float, default=60.0, help="seconds of publishing per rate")
    ap.add_argument("--compression", choices=["zstd", "lz4", "none"], default="zstd")
    ap.add_argument("--level", type=int, default=1)
    ap.add_argument("--directory", default=str(ROOT / "data" / "bench_recorder"))
    ap.add_argument("--keep", action="store_true", help="keep the recordings")
    args = ap.parse_args()

    os.environ["LOADER_ZENOH_NAMESPACE"] = f"bench-{uuid.uuid4().hex[:8]}"
    config = recorder_config(args.compression, args.level)
    frames = [codec.encode(rgbd_frame(seed)).obj for seed in range(4)]   # bytearrays
    directory = Path(args.directory)
    svc = Service("bench_source", argv=["--config", str(config), "--log-level", "warning"])
    results = []
    try:
        for rate in args.rates or [args.rate]:
            results.append(one_rate(svc, frames, rate, args.duration, config, directory))
            r = results[-1]
            print(f"{r['rate']:5.1f} Hz x {args.duration:g} s: sent {r['sent']}, in the files {r['recorded']}, "
                  f"recorder dropped {r['dropped']}, lost before the recorder {r['sent'] - r['recorded'] - r['dropped']}, "
                  f"publisher late {r['late']}; recorder CPU "
                  f"{r['cpu'] * 100:.0f} % of a core; payload {r['raw_mb_s']:.1f} MB/s, to disk "
                  f"{r['disk_mb_s']:.1f} MB/s ({args.compression} {args.level}: ratio {r['ratio']:.2f}), "
                  f"drain after the last frame {r['drain_s']:.1f} s, {r['files']} file(s)", flush=True)
    finally:
        svc.close()
        if not args.keep:
            shutil.rmtree(directory, ignore_errors=True)
    print(f"frame {len(frames[0]):,d} B; host load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    for r in results:
        ok = r["recorded"] == r["sent"] and r["dropped"] == 0
        print(f"  {r['rate']:5.1f} Hz: {'all recorded' if ok else 'LOST ' + str(r['sent'] - r['recorded'])}")


if __name__ == "__main__":
    main()
