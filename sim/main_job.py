"""The main job: the whole stack as local processes, the plant on a random scene, every log it can
load into the bunk, an MCAP recording, and a summary.

    python -m sim.main_job [--seed N] [--logs K] [--speed S] [--timeout-s T] [--set SECTION.KEY=VALUE]

Writes out/main_job/summary.json (also printed), the scene it ran (scene.json), the services'
logs (logs/) and the recorder's MCAP files (recordings/).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import queue
import sys
import time
import tomllib
import uuid
from pathlib import Path

import numpy as np

from crane import description as desc
from runtime.launcher import Stack
from schemas import codec, keys
from sim.scenes import Scene, random_scene, scene_to_json

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "out" / "main_job"


# --- deployment file for one run ---------------------------------------------------------------

def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as TOML")


def dump_toml(doc: dict) -> str:
    """TOML text of nested tables of scalars and lists (every table becomes a [section])."""
    lines: list[str] = []

    def table(prefix: str, node: dict) -> None:
        if prefix:
            lines.append(f"\n[{prefix}]")
        lines.extend(f"{k} = {_toml_value(v)}" for k, v in node.items() if not isinstance(v, dict))
        for k, v in node.items():
            if isinstance(v, dict):
                table(f"{prefix}.{k}" if prefix else k, v)

    table("", doc)
    return "\n".join(lines).lstrip() + "\n"


def run_config(path: Path, overrides: dict[str, dict], base: Path = ROOT / "config" / "sim.toml") -> Path:
    """`base` (config/sim.toml) with some settings replaced, written to `path`."""
    doc = tomllib.loads(Path(base).read_text())
    for section, values in overrides.items():
        node = doc
        for part in section.split("."):
            node = node.setdefault(part, {})
        node.update(values)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(dump_toml(doc))
    tomllib.loads(path.read_text())   # what we wrote must read back
    return path


def namespace_env(namespace: str) -> dict[str, str]:
    """Run a stack in its own Zenoh namespace (the launcher's session and every service it starts
    get it through Stack(env=...)) and on its own simulated CAN bus: udp_multicast
    is not namespaced, so two stacks on one group and port would drive each other's crane."""
    seed = int(hashlib.sha1(namespace.encode()).hexdigest(), 16)
    env = {"LOADER_ZENOH_NAMESPACE": namespace,
           "LOADER_CAN_CHANNEL": f"239.76.{1 + seed % 254}.{1 + (seed >> 8) % 254}",
           "LOADER_CAN_PORT": str(30000 + (seed >> 16) % 30000)}
    return env


def parse_overrides(items: list[str]) -> dict[str, dict]:
    """--set section.key=value (value in TOML syntax, else a string) as run_config overrides."""
    overrides: dict[str, dict] = {}
    for item in items:
        name, sep, text = item.partition("=")
        section, dot, key = name.rpartition(".")
        if not sep or not dot or not key:
            raise SystemExit(f"--set {item!r}: expected section.key=value")
        try:
            value = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            value = text
        overrides.setdefault(section, {})[key] = value
    return overrides


def merge(*tables: dict[str, dict]) -> dict[str, dict]:
    out: dict[str, dict] = {}
    for table in tables:
        for section, values in table.items():
            out.setdefault(section, {}).update(values)
    return out


COUNTING_WEIGHTS = ("counting.pt", "opening.pt")


def verification_plan(doc: dict) -> tuple[dict, list[str], str]:
    """Overrides and excluded services so a run verifies held logs with what is there: the
    counting service's grapple_state needs its trained networks; without them the pile is
    re-perceived instead (the coordinator's "perception" source) and counting is not started."""
    if doc.get("coordinator", {}).get("verify_source", "grapple_state") != "grapple_state":
        return {}, ["counting"], ""
    counting = doc.get("counting", {})
    weights = ROOT / counting.get("weights_dir", "models/counting/weights")
    missing = [f for f in (*COUNTING_WEIGHTS, counting.get("unet_file", "unet_rgbd.pt"))
               if not (weights / f).exists()]
    if not missing:
        return {}, [], ""
    return ({"coordinator": {"verify_source": "perception"}}, ["counting"],
            f"counting weights {', '.join(missing)} not in {weights}: verifying by re-perception")


# --- scene -------------------------------------------------------------------------------------

def job_scene(seed: int, max_logs: int | None) -> Scene:
    """A random multi-pile scene; with max_logs, whole piles nearest the base up to that many."""
    scene = random_scene(seed)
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


def in_bunk(position) -> bool:
    """Truth: a log centroid between the bunk's stakes, above its bed."""
    b = desc.BUNK
    x, y, z = position
    return (abs(x - b.centre[0]) <= 0.5 * b.length + 0.5 and abs(y - b.centre[1]) <= 0.5 * b.width
            and z >= b.bed_height - 0.05)


# --- run ---------------------------------------------------------------------------------------

def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=int(time.time()) % 10000, help="scene seed (default: random)")
    ap.add_argument("--logs", type=int, default=None, help="at most this many logs in the scene")
    ap.add_argument("--speed", type=float, default=2.0,
                    help="plant speed, x real time (the CAN bus runs in wall time: much faster and the "
                         "crane gets its setpoints at too few per simulated second)")
    ap.add_argument("--timeout-s", type=float, default=1800.0, help="wall-clock limit")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="override a setting of config/sim.toml for this run (repeatable)")
    args = ap.parse_args(argv)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    scene = job_scene(args.seed, args.logs)
    scene_path = out / "scene.json"
    scene_path.write_text(scene_to_json(scene))
    config = run_config(out / "config.toml", merge({
        "plant": {"scene": str(scene_path), "speed": args.speed, "seed": args.seed},
        "recorder": {"directory": str(out / "recordings")},
        "coordinator": {"state_file": str(out / "inventory.json"), "mode": "load"},
        # the coordinator asks for each render (render_request); renders of every target_cluster
        # would queue ahead of its request in the grasp service
        "rendering": {"render_on_target": False},
    }, parse_overrides(args.set)))
    fallback, excluded, note = verification_plan(tomllib.loads(config.read_text()))
    if fallback:
        config = run_config(config, fallback, base=config)
    if note:
        print(f"main job: {note}", flush=True)
    (out / "inventory.json").unlink(missing_ok=True)
    namespace = f"mainjob-{uuid.uuid4().hex[:8]}"
    print(f"main job: seed {args.seed}, scene {scene.name} with {len(scene.logs)} logs, "
          f"plant speed {args.speed or 'max'}, namespace {namespace}", flush=True)

    events: queue.Queue = queue.Queue()
    latest: dict = {}
    started, started_wall = time.monotonic(), time.time()
    summary: dict = {"seed": args.seed, "scene": scene.name, "logs_in_scene": len(scene.logs)}
    with Stack(config=str(config), env=namespace_env(namespace), exclude=excluded,
               log_dir=out / "logs") as stack:
        zs = stack.session

        def sub(name, handler):
            key = keys.lookup(name)
            return zs.declare_subscriber(key.expr, lambda s: handler(codec.decode(s.payload.to_bytes(), key.msgtype)))

        subs = [sub("cycle_events", events.put),
                sub("inventory", lambda m: latest.__setitem__("inventory", m)),
                sub("sim_truth_logs", lambda m: latest.__setitem__("truth", m)),
                sub("sim_clock", lambda m: latest.__setitem__("clock", m))]
        finish = None
        while time.monotonic() - started < args.timeout_s:
            try:
                ev = events.get(timeout=1.0)
            except queue.Empty:
                continue
            print(f"  cycle {ev.cycle:3d} {ev.kind:10s} {ev.from_state:>9s} -> {ev.to_state:<9s} {ev.reason}", flush=True)
            if ev.kind == "done":
                finish = ev
                break
        time.sleep(1.0)   # last truth frame after the final motion
        truth = latest.get("truth")
        inventory = latest.get("inventory")
        clock = latest.get("clock")
        for s in subs:
            s.undeclare()
    wall = time.monotonic() - started
    loaded_truth = sum(in_bunk((l.pose.position.x, l.pose.position.y, l.pose.position.z))
                       for l in truth.logs) if truth else None
    cycle_times = list(map(float, inventory.cycle_times)) if inventory else []
    summary.update({
        "finished": finish is not None,
        "finish_reason": finish.reason if finish else f"timed out after {args.timeout_s:.0f} s wall",
        "grasps_attempted": int(inventory.grasps_attempted) if inventory else 0,
        "grasps_succeeded": int(inventory.grasps_succeeded) if inventory else 0,
        "logs_loaded": int(inventory.logs_loaded) if inventory else 0,
        "logs_in_bunk_truth": loaded_truth,
        "cycles": int(inventory.cycles) if inventory else 0,
        "cycle_times_sim_s": [round(t, 2) for t in cycle_times],
        "mean_cycle_time_sim_s": round(float(np.mean(cycle_times)), 2) if cycle_times else None,
        "sim_time_s": round(codec.seconds(clock.clock), 1) if clock else None,
        "wall_time_s": round(wall, 1),
        "recordings": sorted(str(p.relative_to(ROOT)) if p.is_relative_to(ROOT) else str(p)
                             for p in (out / "recordings").glob("*.mcap") if p.stat().st_mtime >= started_wall),
    })
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2))
    print(f"summary: {out / 'summary.json'}")
    return 0 if finish is not None else 1


if __name__ == "__main__":
    sys.exit(main())
