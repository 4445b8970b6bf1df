"""Grasping evaluations of thesis chapter 4 through the real multi-process stack.

    python -m sim.eval_loading table44 [--attempts 5] [--configs 1-12] [--seed 0]
    python -m sim.eval_loading table411 [--logs 60] [--seed 0]

table44 (Tables 4.4/4.5 protocol, 4.3): for each of the 12 Table 4.3 configurations, 5 attempts on
freshly randomised scenes; the whole stack runs (plant --speed 0 on the sim clock, CAN bridge,
perception, clustering, rendering, grasp, trajectory, coordinator in pick mode) and each attempt
is perceive -> plan -> move to the grasp -> close -> lift. Judged from the simulator's truth by the
rules below. table411 (4.5.2): 60 random single logs rendered by the rendering service with the
virtual camera at yaw 0 and aligned (log yaw - camera yaw = 0.79 rad), each grasp plan classed
O / NI / F. Writes sim/results/loading/<table>.{md,json,png}.

Rules (ground truth = the plant's log poses before the grasp, its held-log ids after the lift):
- success: at least one log held and no held log's lowest point within GROUND_CONTACT_M of the
  ground.
- a success is optimal unless NI (the grasp point is nearer an end of the grasped log than its
  centre, |along| > L/4, or a grasped log lay under a log that was not grasped) or MA (grapple
  yaw more than 30 deg from the grasped log's axis); such a grasp is put down to SE instead when
  the grasped logs' estimates were off: no estimate within SE_MATCH_M, or centroid error >
  SE_CENTROID_M, yaw error > SE_YAW_DEG, length error > SE_LENGTH_M.
- 4.11: O (|along| <= L/4 and angle <= 30 deg), NI (NI-L: |along| > L/4; NI-A: 30-60 deg),
  F (F-L: the grasp point off the log, lateral > radius + F_LATERAL_SLACK_M or |along| > L/2;
  F-A: angle > 60 deg).
"""
from __future__ import annotations

import argparse
import json
import math
import queue
import sys
import time
import uuid
from dataclasses import asdict
from pathlib import Path

import numpy as np
from tqdm import tqdm

from runtime.client import Listener, sim_time
from runtime.launcher import Stack
from schemas import codec, frames
from sim.deployment import merge, namespace_env, parse_overrides, run_config
from sim.loading_judge import (TrueLog, classify_plan, held_log_ids, judge_attempt,
                               true_log_from_msg)
from sim.loading_tables import table44_markdown, table44_plot, table411_markdown, table411_plot
from sim.scenes import scene_to_json, table43_scene

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "sim" / "results" / "loading"
T = codec.msgtype

# --- talking to the stack ----------------------------------------------------------------------

def wait_sim(listener: Listener, dt: float, wall_limit: float = 30.0) -> None:
    end = sim_time(listener) + dt
    deadline = time.monotonic() + wall_limit
    while sim_time(listener) < end and time.monotonic() < deadline:
        time.sleep(0.02)


def truth_logs_after(listener: Listener, t: float, wall_limit: float = 20.0):
    deadline = time.monotonic() + wall_limit
    while time.monotonic() < deadline:
        msg = listener.get("sim_truth_logs")
        if msg is not None and codec.seconds(msg.header.stamp) >= t:
            return msg
        time.sleep(0.02)
    raise TimeoutError("no sim truth after the reset")


def reset_scene(listener: Listener, scene, seed: int) -> None:
    """Reset the plant to `scene` and wait until its truth shows the new logs, settled."""
    t = sim_time(listener)
    listener.put("sim_command", T("loader_msgs/msg/SimCommand")(
        header=codec.header(t), command="reset", scene=scene_to_json(scene), seed=seed))
    want = {l.id: np.array(l.position[:2]) for l in scene.logs}
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        msg = truth_logs_after(listener, t)
        got = {int(l.id): np.array([l.pose.position.x, l.pose.position.y]) for l in msg.logs}
        if set(got) == set(want) and all(np.linalg.norm(got[i] - want[i]) < 0.5 for i in want):
            return
        t = codec.seconds(msg.header.stamp) + 1e-3
    raise TimeoutError(f"plant did not reset to {scene.name}")


def grasp_weights(config: Path) -> str:
    """The grasp network a run used ("" in [grasp] is the shipped models/grasp/weights/ours.pt)."""
    import tomllib
    return tomllib.loads(Path(config).read_text()).get("grasp", {}).get("weights", "") or "models/grasp/weights/ours.pt"


# --- Table 4.4 -----------------------------------------------------------------------------------

def run_table44(args) -> dict:
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    config = run_config(out / "table44_config.toml", merge({
        # The CAN bus runs in wall time (the bridge's 100 Hz cycle): faster than --speed 4 the
        # crane would get its setpoints at under 25 Hz of simulated time.
        "plant": {"speed": args.speed, "seed": args.seed},
        # nothing here reads the grapple view (counting is not started), and the crane camera is
        # only read while perceiving: 1 frame per sim second keeps the renderer from taking a core
        "cameras": {"grapple_rate_hz": 0.0, "crane_rate_hz": 1.0},
        "coordinator": {"mode": "pick", "autostart": False, "max_failed_cycles": 1},
        "rendering": {"render_on_target": False},
    }, parse_overrides(args.set)))
    namespace = f"eval44-{uuid.uuid4().hex[:8]}"
    attempts = []
    started = time.monotonic()
    configs = parse_range(args.configs)
    with Stack(config=str(config), env=namespace_env(namespace),
               exclude=["recorder", "counting"],
               log_dir=out / "logs44", echo=lambda *_: None) as stack:
        listener = Listener(stack.session,
                            latest=("sim_clock", "sim_truth_logs"),
                            queued=("cycle_events", "grasp", "render_request", "sim_truth_grapple",
                                    "motion_status"))
        try:
            progress = tqdm(total=len(configs) * args.attempts, desc="table 4.4", unit="attempt")
            for number in configs:
                for attempt in range(args.attempts):
                    record = one_attempt(listener, number, attempt, args)
                    record["wall_s"] = round(time.monotonic() - started, 1)
                    attempts.append(record)
                    progress.update(1)
                    progress.set_postfix(ok=sum(a["success"] for a in attempts),
                                         optimal=sum(a["category"] == "O" for a in attempts))
            progress.close()
        finally:
            listener.close()
    wall = time.monotonic() - started
    return {"attempts": attempts, "wall_s": round(wall, 1), "seed": args.seed,
            "grasp_weights": grasp_weights(config), "plant_speed": args.speed}


def one_attempt(listener: Listener, number: int, attempt: int, args) -> dict:
    scene = table43_scene(number, attempt, args.seed)
    record = {"config": number, "attempt": attempt, "scene": scene.name, "logs": len(scene.logs)}
    try:
        reset_scene(listener, scene, args.seed * 1000 + number * 10 + attempt)
    except TimeoutError as exc:
        record.update(success=False, category="F", reasons=[f"reset: {exc}"])
        return record
    before_msg = truth_logs_after(listener, sim_time(listener))
    before = [true_log_from_msg(l) for l in before_msg.logs]
    for name in ("cycle_events", "grasp", "render_request", "sim_truth_grapple", "motion_status"):
        listener.drain(name)
    t0 = sim_time(listener)
    wall0 = time.monotonic()
    listener.put("cycle_control", T("loader_msgs/msg/CycleCommand")(
        header=codec.header(t0), command="start", cycle=0))
    done, events = None, []
    while time.monotonic() - wall0 < args.attempt_timeout_s:
        try:
            ev = listener.queues["cycle_events"].get(timeout=0.5)
        except queue.Empty:
            continue
        events.append(f"{ev.kind}: {ev.from_state}->{ev.to_state} {ev.reason}")
        if ev.kind == "done":
            done = ev
            break
    grasps = drain_list(listener.queues["grasp"])
    renders = drain_list(listener.queues["render_request"])
    record.update(events=events, trace=attempt_trace(listener, t0), sim_s=round(sim_time(listener) - t0, 2),
                  attempt_wall_s=round(time.monotonic() - wall0, 1))
    if done is None:
        listener.put("cycle_control", T("loader_msgs/msg/CycleCommand")(
            header=codec.header(sim_time(listener)), command="stop", cycle=0))
        record.update(success=False, category="F", reasons=["attempt timed out"])
        return record
    if not done.reason.startswith("picked"):
        record.update(success=False, category="F", reasons=[done.reason])
        return record
    wait_sim(listener, 1.0)      # let the load hang still before judging
    after = [true_log_from_msg(l) for l in truth_logs_after(listener, sim_time(listener)).logs]
    record["trace"] += attempt_trace(listener, t0)
    grapple = listener.get("sim_truth_grapple")
    held_ids = held_log_ids(before, after)
    record["plant_held_count"] = int(grapple.log_count) if grapple is not None else None
    grasp = grasps[-1] if grasps else None
    estimates = [true_log_from_msg(l) for l in renders[-1].cluster.logs] if renders else []
    point = (grasp.position.x, grasp.position.y, grasp.position.z) if grasp else (0.0, 0.0, 0.0)
    verdict = judge_attempt(before, after, held_ids, point, float(grasp.yaw) if grasp else 0.0, estimates)
    record.update(asdict(verdict), held=held_ids, grasp=[round(v, 3) for v in point] + [round(float(grasp.yaw), 3)] if grasp else None)
    return record


def attempt_trace(listener: Listener, t0: float) -> list[str]:
    """What the tongs and the motion did (sim seconds since the start), to tell failures apart:
    motion phases and, from the plant's truth, the opening and held count whenever they change."""
    lines = [(codec.seconds(m.header.stamp), f"motion {m.action} {m.phase} {m.state} {m.reason}".strip())
             for m in drain_list(listener.queues["motion_status"])]
    last = None
    for g in drain_list(listener.queues["sim_truth_grapple"]):
        now = (round(g.opening_cm / 5) * 5, int(g.log_count))
        if now != last:
            lines.append((codec.seconds(g.header.stamp), f"tongs {g.opening_cm:.0f} cm, {g.log_count} held"))
            last = now
    return [f"{t - t0:6.2f} {text}" for t, text in sorted(lines)]


def drain_list(q: queue.Queue) -> list:
    items = []
    while not q.empty():
        items.append(q.get_nowait())
    return items


def parse_range(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        if "-" in part:
            a, b = part.split("-")
            out += list(range(int(a), int(b) + 1))
        else:
            out.append(int(part))
    return out


# --- Table 4.11 --------------------------------------------------------------------------------

def random_single_logs(n: int, seed: int) -> list[TrueLog]:
    """Thesis 4.5.2: lengths 1.5-3.5 m, diameters 0.15-0.3 m, random orientation, on the ground."""
    rng = np.random.default_rng([seed, 411])
    logs = []
    for i in range(n):
        r, b = rng.uniform(3.5, 5.5), rng.uniform(-0.5, 0.5)
        d = float(rng.uniform(0.15, 0.3))
        logs.append(TrueLog(i, (r * math.cos(b), r * math.sin(b), 0.5 * d), float(rng.uniform(-math.pi / 2, math.pi / 2)),
                            0.0, float(rng.uniform(1.5, 3.5)), d))
    return logs


def cluster_of(log: TrueLog):
    quat = (0.0, 0.0, math.sin(0.5 * log.yaw), math.cos(0.5 * log.yaw))
    msg = T("loader_msgs/msg/Log")(id=log.id, pose=codec.pose(log.centre, quat), roll=0.0, pitch=0.0,
                                   yaw=log.yaw, length=log.length, diameter=log.diameter,
                                   confidence=1.0, visible_fraction=1.0)
    Point = T("geometry_msgs/msg/Point")
    return T("loader_msgs/msg/LogCluster")(id=log.id, centre=Point(x=log.centre[0], y=log.centre[1], z=log.centre[2]),
                                           distance_to_base=float(np.hypot(*log.centre[:2])), logs=[msg])


def run_table411(args) -> dict:
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    logs = random_single_logs(args.logs, args.seed)
    result = {"seed": args.seed, "cases": {}}
    started = time.monotonic()
    for case, align in (("unaligned", False), ("aligned", True)):
        config = run_config(out / f"table411_{case}.toml", merge({
            "clock": {"source": "wall"},
            "rendering": {"align_yaw": align, "render_on_target": False, "view_yaw_offsets": [0.0]},
        }, parse_overrides(args.set)))
        namespace = f"eval411-{uuid.uuid4().hex[:8]}"
        plans = []
        with Stack(config=str(config), env=namespace_env(namespace),
                   only=["rendering", "grasp"], log_dir=out / f"logs411_{case}", echo=lambda *_: None) as stack:
            listener = Listener(stack.session, queued=("grasp",))
            try:
                time.sleep(1.0)
                for log in tqdm(logs, desc=f"table 4.11 {case}", unit="log"):
                    rid = 411_000 + (1000 if align else 0) + log.id
                    listener.put("render_request", T("loader_msgs/msg/RenderRequest")(
                        header=codec.header(time.time(), frames.BASE), request_id=rid, cluster=cluster_of(log)))
                    grasp = None
                    deadline = time.monotonic() + 20.0
                    while time.monotonic() < deadline:
                        try:
                            g = listener.queues["grasp"].get(timeout=0.5)
                        except queue.Empty:
                            continue
                        if g.request_id == rid:
                            grasp = g
                            break
                    if grasp is None:
                        plans.append({"log": asdict(log), "class": "F", "case": "no grasp", "grasp": None})
                        continue
                    point = (grasp.position.x, grasp.position.y, grasp.position.z)
                    cls, sub = classify_plan(log, point, float(grasp.yaw))
                    plans.append({"log": asdict(log), "class": cls, "case": sub,
                                  "grasp": [round(v, 3) for v in point] + [round(float(grasp.yaw), 3)]})
            finally:
                listener.close()
        counts = {k: sum(p["class"] == k for p in plans) for k in ("O", "NI", "F")}
        result["cases"][case] = {"counts": counts, "plans": plans}
    result["wall_s"] = round(time.monotonic() - started, 1)
    result["grasp_weights"] = grasp_weights(config)
    return result


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="table", required=True)
    t44 = sub.add_parser("table44", help="Tables 4.4/4.5 protocol through the whole stack")
    t44.add_argument("--attempts", type=int, default=5)
    t44.add_argument("--configs", default="1-12")
    t44.add_argument("--seed", type=int, default=0)
    t44.add_argument("--attempt-timeout-s", type=float, default=90.0, help="wall limit per attempt")
    t44.add_argument("--speed", type=float, default=4.0, help="plant speed (x real time)")
    t411 = sub.add_parser("table411", help="Table 4.11 protocol through rendering and grasp")
    t411.add_argument("--logs", type=int, default=60)
    t411.add_argument("--seed", type=int, default=0)
    for p in (t44, t411):
        p.add_argument("--out", type=Path, default=RESULTS, help="results folder (default %(default)s)")
        p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                       help="override a setting of config/sim.toml for this run (repeatable)")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.table == "table44":
        result = run_table44(args)
        text = table44_markdown(result)
        table44_plot(result, args.out / "table44.png")
        name = "table44"
    else:
        result = run_table411(args)
        text = table411_markdown(result)
        table411_plot(result, args.out / "table411.png")
        name = "table411"
    (args.out / f"{name}.json").write_text(json.dumps(result, indent=1))
    (args.out / f"{name}.md").write_text(text)
    print(text)
    print(f"results: {args.out / name}.md, .json, .png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
