"""The yard benchmark: the whole stack (counting service included) clears random yards, and the
plant's truth scores what ended in the bunk.

    python -m sim.eval_yard [--yards 20] [--first-seed 0] [--chaos] [--speed 3] [--record] [--harvest]
                            [--out DIR] [--set SECTION.KEY=VALUE]

Each yard (sim/scenes/yard.py): 2-4 piles anywhere over the crane's slewing range, 8-20 logs,
some just out of reach. Per yard it records the logs in the scene, the reachable ones and those
in the bunk (truth), the counted inventory, grasps, logs per grasp, cycles and their mean time,
logs per simulated hour, wall time, and every reachable log left by kind of failure. Writes
sim/results/yard/summary.{md,json,png} (sim/yard_report.py), one folder per yard beside them
(scene, config, service logs, events). `--chaos` SIGKILLs a random pipeline service every 60
simulated seconds; the launcher restarts it. `--harvest` keeps the grapple frames of every load
turned to the camera, labelled from truth, as counting training data (sim/grapple_harvest.py).
The main job (sim/main_job.py) is one yard of this.
"""
from __future__ import annotations

import argparse
import json
import math
import queue
import random
import re
import sys
import threading
import time
import tomllib
import uuid
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from crane import description as desc
from runtime.client import Listener, sim_time
from runtime.launcher import Stack
from schemas import codec, keys
from sim.cycle_phases import (cycle_phases, load_losses, log_volume_m3, phase_at, phase_statistics,
                              running_phases, swing_amplitudes, swing_statistics)
from sim.deployment import (merge, namespace_env, parse_overrides, run_config, stop_on_sigterm, truth_in_bunk,
                            verification_plan)
from sim.grapple_harvest import Harvest
from sim.scenes import Scene, scene_to_json
from sim.scenes.yard import random_yard, reachable
from sim.yard_report import FAILURE_KINDS, print_progress, write_summary

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "sim" / "results" / "yard"
# What --chaos may kill: the pipeline, not the plant (the crane) or the recorder.
CHAOS_SERVICES = ("perception", "clustering", "rendering", "grasp", "trajectory", "can_bridge",
                  "counting", "coordinator")
GRASP_AT = re.compile(r"grasp at \((-?[\d.]+), (-?[\d.]+), (-?[\d.]+)\)")


def chaos_monkey(stack: Stack, listener: Listener, period_s: float, stop: threading.Event,
                 rng: random.Random, kills: list, echo) -> None:
    """SIGKILL a random pipeline service every `period_s` of simulated time."""
    next_t = sim_time(listener) + period_s
    while not stop.wait(0.5):
        if sim_time(listener) >= next_t:
            name = rng.choice([n for n in CHAOS_SERVICES if n in stack.processes])
            echo(f"  chaos: SIGKILL {name} at {sim_time(listener):.0f} s sim")
            stack.kill(name)
            kills.append({"service": name, "sim_s": round(sim_time(listener), 1)})
            next_t = sim_time(listener) + period_s


# --- scoring -----------------------------------------------------------------------------------

def truth_positions(truth) -> list[tuple[tuple[float, float, float], float]]:
    return [((l.pose.position.x, l.pose.position.y, l.pose.position.z), float(l.yaw)) for l in truth.logs]


def max_attempts_per_target(grasps: list[tuple[float, float, bool]], radius: float = 0.15) -> int:
    """The most grasps at one target: a grasp (x, y, loaded) and the failed ones aimed within
    `radius` of it since the last load taken there (a load taken ends that target; the next
    grasp at a stacked spot aims at another log)."""
    best = 0
    for i, (x, y, _) in enumerate(grasps):
        tries = 1
        for hx, hy, loaded in reversed(grasps[:i]):
            if math.dist((x, y), (hx, hy)) <= radius:
                if loaded:
                    break
                tries += 1
        best = max(best, tries)
    return best


def grasp_outcomes(events: list) -> list[tuple[float, float, bool]]:
    """Each executed grasp (x, y) and whether its load was tallied, from the cycle events."""
    grasps: list[list] = []
    for e in events:
        if e.to_state == "execute" and e.kind == "transition" and (m := GRASP_AT.search(e.reason)):
            grasps.append([float(m.group(1)), float(m.group(2)), False])
        elif e.to_state == "tally" and grasps:
            grasps[-1][2] = True
    return [tuple(g) for g in grasps]


# A log that ends out of reach this far from where it lay at the start was carried there.
CARRIED_M = 1.5
# A log that ends this far from where it lay at the start has moved (a grasp or a drop moved it).
MOVED_M = 0.5


def classify_left(position, yard_map, finish_reason: str, timed_out: bool, moved: bool = True) -> str:
    """Why a reachable log is not in the bunk, from where it lies and the final yard map.
    moved: it does not lie where it lay at the start (a pile laid beside the bunk that the crane
    never lifted is not a log dropped there: yards 1034, 1035 and 1042 counted theirs so)."""
    xy = np.array(position[:2])
    bunk = np.array(desc.BUNK.centre)
    if moved and np.linalg.norm(xy - bunk) <= 3.0:
        return "dropped_in_carry"    # it fell at the bunk
    if yard_map is not None:
        for log, reason in zip(yard_map.left, yard_map.left_reasons):
            if math.hypot(log.pose.position.x - xy[0], log.pose.position.y - xy[1]) <= 0.8:
                return "grasp_missed" if "missed" in reason else "unreachable"
        for log in yard_map.logs:
            if math.hypot(log.pose.position.x - xy[0], log.pose.position.y - xy[1]) <= 0.8:
                if timed_out:
                    return "timeout"
                if finish_reason.startswith("bunk full"):
                    return "bunk_full"
                return "grasp_missed"   # still a target when the job gave up
    return "timeout" if timed_out else "never_seen"


HELD = re.compile(r"(\d+) log\(s\) held")
PROBABILITIES = re.compile(r"class probabilities ([\d. ]+)\)")


def verdict(ev, truth_grapple) -> dict:
    """What the coordinator concluded after a lift, beside the plant's truth at that moment (and
    the counting network's mean class probabilities over the frames it counted, when it said)."""
    m = HELD.search(ev.reason)
    out = {"cycle": int(ev.cycle), "counted": int(m.group(1)) if m else 0,
           "held_truth": int(truth_grapple.log_count) if truth_grapple is not None else -1}
    if p := PROBABILITIES.search(ev.reason):
        out["probabilities"] = [float(v) for v in p.group(1).split()]
    return out


GRASP_AT = re.compile(r"grasp at \(([-\d.]+), ([-\d.]+), ([-\d.]+)\) yaw ([-\d.]+)")


def aimed_truth(reason: str, truth) -> dict:
    """The true log nearest a grasp the coordinator sent (for a miss: what it was aimed at):
    its diameter, how far its axis lies from the grasp point, the yaw between them, its pitch, and
    how many logs lie over it there."""
    m = GRASP_AT.search(reason)
    if m is None or not truth or not truth.logs:
        return {}
    x, y, z, yaw = map(float, m.groups())
    rows = []
    for log in truth.logs:
        p = log.pose.position
        u = np.array([math.cos(log.yaw) * math.cos(log.pitch), math.sin(log.yaw) * math.cos(log.pitch)])
        d = np.array([x - p.x, y - p.y])
        along = float(d @ u) / max(float(u @ u), 1e-9)
        lateral = float(np.linalg.norm(d - along * u))
        rows.append((lateral, along, log))
    lateral, along, log = min(rows, key=lambda r: r[0] + 0.1 * abs(r[1]))
    over = sum(1 for lat, _, other in rows if other is not log and lat < 0.5 * (log.diameter + other.diameter)
               and other.pose.position.z > log.pose.position.z)
    gap = abs((yaw - log.yaw + math.pi / 2) % math.pi - math.pi / 2)
    return {"diameter": round(log.diameter, 3), "lateral_m": round(lateral, 3), "along_m": round(along, 2),
            "yaw_gap_deg": round(math.degrees(gap), 1), "pitch_deg": round(math.degrees(log.pitch), 1),
            "centroid_z": round(log.pose.position.z, 3), "grasp_z": z, "logs_over": over}


def bunk_losses(truths: list, statuses: list) -> list[dict]:
    """Logs that lay in the bunk and left it (truth frames in order): when, in which motion
    phase, and from where to where (base frame, m). A log lies in the bunk when its centroid is
    in it no higher than the stakes' tops: a load carried over them, or lifted out stuck in the
    tongs, has left it."""
    top = desc.BUNK.bed_height + desc.BUNK.stake_height
    phases = running_phases(statuses)
    was: dict[int, tuple] = {}
    out = []
    for truth in sorted(truths, key=lambda m: codec.seconds(m.header.stamp)):
        t = codec.seconds(truth.header.stamp)
        for log in truth.logs:
            p = (log.pose.position.x, log.pose.position.y, log.pose.position.z)
            if truth_in_bunk(log) and p[2] <= top:
                was[log.id] = p
            elif log.id in was:
                action, phase = phase_at(phases, t)
                out.append({"t": round(t, 2), "log": int(log.id), "action": action, "phase": phase,
                            "from": [round(v, 2) for v in was.pop(log.id)], "to": [round(v, 2) for v in p]})
    return out


def bunk_count(truth) -> int:
    return sum(truth_in_bunk(log) for log in truth.logs) if truth else -1


def verify_summary(verdicts: list[dict]) -> dict:
    """How the verification in the loop did: misses that held nothing, misses that held logs
    (the count said 0), and counts of a held load against the truth."""
    held = [v for v in verdicts if v["counted"] > 0]
    return {"misses_empty": sum(1 for v in verdicts if v["counted"] == 0 and v["held_truth"] == 0),
            "misses_holding": sum(1 for v in verdicts if v["counted"] == 0 and v["held_truth"] > 0),
            "held_counted_right": sum(1 for v in held if v["counted"] == v["held_truth"]),
            "held_counted": len(held),
            # loads that lost logs between the count at the pile and the bunk, by the truth
            "lost_before_bunk": sum(1 for v in held if 0 <= v.get("arrived_truth", v["held_truth"]) < v["held_truth"])}


def score(scene: Scene, latest: dict, sim_s: float, events: list, finish, wall_s: float, timed_out: bool,
          initial=None) -> dict:
    """The yard's record from the final truth; `initial`: the plant's logs before the first grasp.
    A log counts as reachable when it was at the start or is at the end: one the crane dropped or
    pushed out of reach is a loss, not a log that was never the job's."""
    truth = latest.get("sim_truth_logs")
    inventory = latest.get("inventory")
    yard_map = latest.get("yard_map")
    finish_reason = finish.reason if finish else "timed out"
    logs = truth_positions(truth) if truth else []
    ids = [l.id for l in truth.logs] if truth else []
    start = ({l.id: (reachable(*pose), pose[0]) for l, pose in zip(initial.logs, truth_positions(initial))}
             if initial is not None else {})
    bunk = [truth_in_bunk(log) for log in truth.logs] if truth else []
    volume = sum(log_volume_m3(l.length, l.diameter) for l, b in zip(truth.logs, bunk) if b) if truth else 0.0
    reach_now = [reachable(p, yaw) for p, yaw in logs]
    reach = [b or start.get(i, (False,))[0] or r for i, b, r in zip(ids, bunk, reach_now)]
    failures = dict.fromkeys(FAILURE_KINDS, 0)
    left = []
    for i, (p, yaw), b, r, r_now in zip(ids, logs, bunk, reach, reach_now):
        r_axis = math.hypot(p[0] - desc.DH_TABLE[0].a, p[1])
        if b:
            continue
        if not r:
            left.append({"x": round(p[0], 2), "y": round(p[1], 2), "distance_m": round(r_axis, 2),
                         "reason": "beyond reach (truth)"})
            continue
        shift = math.dist(p[:2], start[i][1][:2]) if i in start else math.inf
        carried = not r_now and i in start and shift > CARRIED_M
        kind = "dropped_in_carry" if carried else classify_left(p, yard_map, finish_reason, timed_out,
                                                                moved=shift > MOVED_M)
        failures[kind] += 1
        left.append({"x": round(p[0], 2), "y": round(p[1], 2), "distance_m": round(r_axis, 2), "reason": kind})
    failures["unload_refused_events"] = sum(1 for e in events if "unload refused" in e.reason)
    cycle_times = list(map(float, inventory.cycle_times)) if inventory else []
    succeeded = int(inventory.grasps_succeeded) if inventory else 0
    counted = int(inventory.logs_loaded) if inventory else 0
    in_bunk_count = int(sum(bunk))
    return {
        "scene": scene.name,
        "logs_in_scene": len(scene.logs),
        "reachable_logs_truth": int(sum(reach)),
        "logs_in_bunk_truth": in_bunk_count,
        "reachable_in_bunk_truth": int(sum(b for b, r in zip(bunk, reach) if r)),
        "inventory_count": counted,
        "grasps_attempted": int(inventory.grasps_attempted) if inventory else 0,
        "grasps_succeeded": succeeded,
        "logs_per_grasp": round(counted / succeeded, 2) if succeeded else 0.0,
        "cycles": int(inventory.cycles) if inventory else 0,
        "mean_cycle_time_sim_s": round(float(np.mean(cycle_times)), 1) if cycle_times else None,
        "cycle_times_sim_s": [round(t, 1) for t in cycle_times],
        "sim_time_s": round(sim_s, 1),
        "wall_time_s": round(wall_s, 1),
        "logs_per_sim_hour": round(3600.0 * in_bunk_count / sim_s, 1) if sim_s > 0 else 0.0,
        "m3_in_bunk_truth": round(volume, 3),
        "m3_per_sim_hour": round(3600.0 * volume / sim_s, 2) if sim_s > 0 else 0.0,
        "finished": finish is not None,
        "finish_reason": finish_reason,
        "area_clear_with_reachable_left": finish_reason.startswith("area clear") and any(
            r and not b for b, r in zip(bunk, reach)),
        "max_attempts_per_target": max_attempts_per_target(grasp_outcomes(events)),
        "failures": failures,
        "left": left,
        "left_reported": [f"{l.pose.position.x:.1f}, {l.pose.position.y:.1f}: {why}"
                          for l, why in zip(yard_map.left, yard_map.left_reasons)] if yard_map else [],
        # where every log ended, so that a run can be scored again under another rule
        "final_truth": [{"id": int(l.id), "xyz": [round(l.pose.position.x, 3), round(l.pose.position.y, 3),
                                                  round(l.pose.position.z, 3)],
                         "pitch": round(float(l.pitch), 3), "length": round(float(l.length), 3),
                         "diameter": round(float(l.diameter), 3), "in_bunk": bool(b)}
                        for l, b in zip(truth.logs, bunk)] if truth else [],
    }


# --- one yard ----------------------------------------------------------------------------------

def drained(listener: Listener, name: str) -> list:
    q, out = listener.queues[name], []
    while not q.empty():
        out.append(q.get_nowait())
    return out


def run_yard(scene: Scene, out: Path, *, seed: int, speed: float = 2.0, timeout_s: float = 1200.0,
             overrides: dict | None = None, chaos_period_s: float = 0.0, record: bool = True,
             harvest: bool = False, echo=print) -> dict:
    """Run the whole stack on `scene` until the coordinator is done (or `timeout_s` of wall
    time); the yard's record, also written to out/record.json. `harvest`: the grapple frames of
    each load facing the camera, labelled from truth, to out/grapple_frames.npz (sim/grapple_harvest.py)."""
    out.mkdir(parents=True, exist_ok=True)
    scene_path = out / "scene.json"
    scene_path.write_text(scene_to_json(scene))
    state_file = out / "inventory.json"
    state_file.unlink(missing_ok=True)
    config = run_config(out / "config.toml", merge({
        "plant": {"scene": str(scene_path), "speed": speed, "seed": seed},
        "recorder": {"directory": str(out / "recordings")},
        "coordinator": {"state_file": str(state_file), "mode": "load"},
        # the coordinator asks for each render (render_request); renders of every target_cluster
        # would queue ahead of its request in the grasp service
        "rendering": {"render_on_target": False},
    }, overrides or {}))
    fallback, excluded, note = verification_plan(tomllib.loads(config.read_text()))
    if fallback:
        config = run_config(config, fallback, base=config)
    if note:
        echo(f"yard: {note}")
    namespace = f"yard-{uuid.uuid4().hex[:8]}"
    started = time.monotonic()
    events: list = []
    verdicts: list = []
    aimed: dict = {}
    holds: list = []                 # the bridge's faults from the grasp's start to its verdict
    hold_total: dict = {}            # and over the yard, by code
    finish = None
    kills: list = []
    if not record:   # the benchmark's yards need no MCAP (0.2-0.3 GB and a third of a core each)
        excluded = [*excluded, "recorder"]
    with Stack(config=str(config), env=namespace_env(namespace), exclude=excluded,
               log_dir=out / "logs", echo=lambda *_: None) as stack:
        listener = Listener(stack.session, latest=("inventory", "yard_map", "sim_truth_logs",
                                                   "sim_truth_grapple", "sim_clock"),
                            queued=("cycle_events", "crane_faults", "motion_status", "sim_truth_joints",
                                    "sim_truth_grapple", "sim_truth_logs"))
        harvester = Harvest(stack.session) if harvest else None
        initial = None   # the logs as they lie before the first grasp (settled)
        stop = threading.Event()
        if chaos_period_s > 0:
            threading.Thread(target=chaos_monkey, args=(stack, listener, chaos_period_s, stop,
                                                        random.Random(seed), kills, echo), daemon=True).start()
        with (out / "events.txt").open("w") as log:
            while time.monotonic() - started < timeout_s:
                try:
                    ev = listener.queues["cycle_events"].get(timeout=1.0)
                except queue.Empty:
                    continue
                events.append(ev)
                if initial is None or (ev.cycle == 0 and ev.to_state != "execute"):
                    initial = listener.get("sim_truth_logs")
                faults = listener.queues["crane_faults"]
                while not faults.empty():   # the bridge's holds and faults since the last event
                    fault = faults.get_nowait()
                    if fault.active:
                        holds.append(fault.code)
                        hold_total[fault.code] = hold_total.get(fault.code, 0) + 1
                if ev.from_state == "grasp" and ev.to_state == "execute" and ev.kind == "transition":
                    aimed = aimed_truth(ev.reason, listener.get("sim_truth_logs"))
                    holds = []
                if ev.from_state == "verify" and ev.kind in ("transition", "abort"):
                    verdicts.append({**verdict(ev, listener.get("sim_truth_grapple")), "aimed": aimed,
                                     "bridge_faults": list(holds)})
                elif ev.from_state == "unload" and ev.to_state == "release" and verdicts:
                    truth_grapple = listener.get("sim_truth_grapple")   # what arrived over the bunk
                    verdicts[-1]["arrived_truth"] = int(truth_grapple.log_count) if truth_grapple else -1
                elif ev.to_state == "tally" and verdicts:   # what the load added to the bunk
                    verdicts[-1]["bunk_truth_after"] = bunk_count(listener.get("sim_truth_logs"))
                line = f"{sim_time(listener):7.1f} s  cycle {ev.cycle:3d} {ev.kind:10s} {ev.from_state:>9s} -> {ev.to_state:<9s} {ev.reason}"
                log.write(line + "\n")
                log.flush()
                if ev.kind in ("done", "abort", "skip", "check") or ev.to_state in ("unload", "tally"):
                    echo("  " + line)
                if ev.kind == "done":
                    finish = ev
                    break
        stop.set()
        time.sleep(1.5)   # the last truth frame after the final motion
        wall = time.monotonic() - started
        record = score(scene, dict(listener.latest), sim_time(listener), events, finish, wall,
                       timed_out=finish is None, initial=initial)
        statuses, joints = drained(listener, "motion_status"), drained(listener, "sim_truth_joints")
        grapples, truths = drained(listener, "sim_truth_grapple"), drained(listener, "sim_truth_logs")
        listener.close()
        if harvester is not None:
            record["harvested_frames"] = harvester.write(out / "grapple_frames.npz")
    phases = cycle_phases(events, statuses)
    swing = swing_amplitudes(statuses, joints)
    record.update({"phases": phase_statistics(phases), "cycle_phases": phases,
                   "swing": swing_statistics(swing), "swing_rad": swing,
                   "load_losses": load_losses(statuses, grapples, joints),
                   "bunk_losses": bunk_losses(truths, statuses)})
    record.update({"seed": seed, "chaos_kills": kills, "verify": verify_summary(verdicts), "verdicts": verdicts,
                   "bridge_faults": hold_total})
    (out / "record.json").write_text(json.dumps(record, indent=2))
    return record


def main(argv=None) -> int:
    stop_on_sigterm()
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--yards", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--chaos", action="store_true", help="SIGKILL a random pipeline service every 60 sim s")
    ap.add_argument("--speed", type=float, default=3.0, help="plant speed, x real time")
    ap.add_argument("--timeout-s", type=float, default=900.0, help="wall-clock limit per yard")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--record", action="store_true", help="run the recorder too (MCAP per yard)")
    ap.add_argument("--harvest", action="store_true",
                    help="keep the grapple frames of each counted load with their truth (grapple_frames.npz per yard)")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="override a setting of config/sim.toml (repeatable)")
    args = ap.parse_args(argv)
    if args.yards < 1 or args.first_seed < 0:
        raise SystemExit("eval_yard: --yards must be >= 1 and --first-seed >= 0")
    overrides = parse_overrides(args.set)
    meta = {"first_seed": args.first_seed, "yards": args.yards, "chaos": args.chaos,
            "command": "python -m sim.eval_yard " + " ".join(argv if argv is not None else sys.argv[1:]),
            "started": datetime.now(timezone.utc).isoformat(timespec="seconds")}
    records = []
    for i in range(args.yards):
        seed = args.first_seed + i
        scene = random_yard(seed)
        print(f"yard {i + 1}/{args.yards}: seed {seed}, {scene.name}, {len(scene.logs)} logs: {scene.description}",
              flush=True)
        records.append(run_yard(scene, args.out / f"yard_{seed}", seed=seed, speed=args.speed,
                                timeout_s=args.timeout_s, overrides=overrides,
                                chaos_period_s=60.0 if args.chaos else 0.0, record=args.record,
                                harvest=args.harvest))
        print_progress(i + 1, args.yards, records[-1])
        write_summary(records, args.out, meta)   # a partial summary after every yard
    totals = write_summary(records, args.out, meta)
    print(json.dumps(totals, indent=2))
    print(f"summary: {args.out / 'summary.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
