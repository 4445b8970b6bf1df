"""The main job: the whole stack as local processes clearing one random yard, an MCAP recording,
and a summary. It is one yard of the yard benchmark (sim/eval_yard.py), through the same code.

    python -m sim.main_job [--seed N] [--logs K] [--speed S] [--timeout-s T] [--set SECTION.KEY=VALUE]

Writes out/main_job/summary.json (also printed): the yard benchmark's fields, `logs_loaded` being
the counted inventory and every plant-truth figure named `..._truth`; beside it the scene
(scene.json), the services' logs (logs/), the cycle events (events.txt) and the recorder's MCAP
files (recordings/).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from sim.deployment import ROOT, parse_overrides, stop_on_sigterm
from sim.eval_yard import run_yard
from sim.scenes import Scene
from sim.scenes.yard import random_yard

OUT = ROOT / "out" / "main_job"


def job_scene(seed: int, max_logs: int | None) -> Scene:
    """The yard of `seed`; with max_logs, whole piles nearest the base up to that many."""
    scene = random_yard(seed)
    if not max_logs or len(scene.logs) <= max_logs:
        return scene
    piles: dict[int, list] = {}
    for log in scene.logs:
        piles.setdefault(log.pile if log.pile is not None else -1, []).append(log)
    order = sorted(piles.values(), key=lambda logs: float(np.hypot(*np.mean([l.position[:2] for l in logs], axis=0))))
    kept: list = []
    for logs in order:
        if len(kept) + len(logs) <= max_logs:
            kept += logs
    if not kept:   # the nearest pile alone is too big: its lowest logs (nothing rests on air)
        kept = sorted(order[0], key=lambda l: l.position[2])[:max_logs]
    return Scene(f"{scene.name}_{len(kept)}logs", tuple(kept), scene.description, scene.source)


def main(argv=None) -> int:
    stop_on_sigterm()
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=int(time.time()) % 10000, help="yard seed (default: random)")
    ap.add_argument("--logs", type=int, default=None, help="at most this many logs (whole piles nearest the base)")
    ap.add_argument("--speed", type=float, default=2.0,
                    help="plant speed, x real time (the CAN bus runs in wall time: much faster and the "
                         "crane gets its setpoints at too few per simulated second)")
    ap.add_argument("--timeout-s", type=float, default=1800.0, help="wall-clock limit")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="override a setting of config/sim.toml for this run (repeatable)")
    args = ap.parse_args(argv)
    scene = job_scene(args.seed, args.logs)
    print(f"main job: seed {args.seed}, {scene.name} with {len(scene.logs)} logs: {scene.description}", flush=True)
    record = run_yard(scene, args.out, seed=args.seed, speed=args.speed, timeout_s=args.timeout_s,
                      overrides=parse_overrides(args.set))
    summary = {"logs_loaded": record["inventory_count"], **record,
               "recordings": sorted(str(p.relative_to(ROOT)) if p.is_relative_to(ROOT) else str(p)
                                    for p in (args.out / "recordings").glob("*.mcap"))}
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2))
    print(f"summary: {args.out / 'summary.json'}")
    return 0 if record["finished"] else 1


if __name__ == "__main__":
    sys.exit(main())
