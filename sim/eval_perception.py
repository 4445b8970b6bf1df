"""Perception evaluation: the 12 Table 4.3 configurations x 5 random placements in the pybullet plant.

    python -m sim.eval_perception [--attempts 5] [--width 1280 --height 720] [--out sim/results/perception]

Each scene is settled in the plant, the crane slewed so the camera sees the pile past the hanging
grapple (--view-offset), the crane camera frame rendered (ZED 2i optics), sent through
the wire encoding as an RgbdFrame and given to the perception pipeline with the camera pose from
encoder forward kinematics, exactly as the service does. Only this harness reads the truth: the
settled log poses and the camera's segmentation image.

A true log's visible fraction = its pixels in the frame / its pixels were it alone in front of the
camera on an image three times as wide and high (so parts outside the frame count as unseen).
Estimates are matched to true logs one to one (Hungarian, on centroid distance) when the estimated
centroid lies on the true log (within its length and 15 cm of its surface) and the yaws agree
within 20 degrees. Floors (issue 4): recall >= 95 % for logs at least half visible; medians:
centroid <= 5 cm, yaw <= 3 deg, length <= 10 cm, diameter <= 2 cm.
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment
from tqdm import tqdm

from cameras import Cylinders, PinholeCamera, render_depth
from crane.kinematics import SLEW_AXIS_X, CraneModel
from schemas import codec, frames
from services.perception.camera_pose import camera_pose
from services.perception.crane_body import CraneBody
from services.perception.pipeline import make_mask_source, perceive
from services.perception.settings import Settings
from sim.plant.plant import Plant
from cameras.stereo import PRESETS, StereoModel
from sim.plant.settings import CameraSettings, PlantSettings
from sim.scenes import table43_scene

FLOORS = {"recall": 0.95, "centroid_m": 0.05, "yaw_deg": 3.0, "length_m": 0.10, "diameter_m": 0.02}
HALF_VISIBLE = 0.5
ROOT = Path(__file__).resolve().parent.parent
SHIPPED_SEGMENTER = ROOT / "models" / "segmentation" / "weights" / "logseg.onnx"


def rgbd_message(frame, t: float):
    k = frame.intrinsics
    msg = codec.msgtype("loader_msgs/msg/RgbdFrame")(
        header=codec.header(t, frames.CRANE_CAMERA_OPTICAL),
        rgb=codec.image_from_array(frame.rgb, "rgb8", t, frames.CRANE_CAMERA_OPTICAL),
        depth=codec.image_from_array(frame.depth, "32FC1", t, frames.CRANE_CAMERA_OPTICAL),
        info=codec.camera_info(k.width, k.height, k.fx, k.fy, k.cx, k.cy, t, frames.CRANE_CAMERA_OPTICAL))
    return codec.decode(codec.encode(msg), "loader_msgs/msg/RgbdFrame")


def visible_fractions(frame, truth) -> dict[int, float]:
    k = frame.intrinsics
    wide = PinholeCamera(3 * k.width, 3 * k.height, k.fx, k.fy, k.cx + k.width, k.cy + k.height)
    out = {}
    for log in truth:
        alone = Cylinders.from_rotations([log.position], [log.rotation], [log.length], [log.diameter])
        _, labels = render_depth(wide, frame.pose[:3, 3], frame.pose[:3, :3], alone, ground=False,
                                 return_labels=True)
        total = int((labels == 0).sum())
        out[log.id] = float((frame.segmentation == log.id).sum() / total) if total else 0.0
    return out


def yaw_error_deg(a: float, b: float) -> float:
    d = (a - b) % math.pi
    return math.degrees(min(d, math.pi - d))


def match(truth, estimates) -> dict[int, int]:
    """true log id -> index of the matched estimate."""
    if not truth or not estimates:
        return {}
    cost = np.full((len(truth), len(estimates)), 1e6)
    for i, log in enumerate(truth):
        axis = log.rotation[:, 0]
        true_yaw = math.atan2(axis[1], axis[0])
        for j, e in enumerate(estimates):
            c = np.array([e.pose.position.x, e.pose.position.y, e.pose.position.z])
            rel = c - log.position
            along = float(rel @ axis)
            lateral = float(np.linalg.norm(rel - along * axis))
            if (abs(along) <= log.length / 2 + 0.1 and lateral <= log.diameter / 2 + 0.15
                    and yaw_error_deg(e.yaw, true_yaw) <= 20.0):
                cost[i, j] = float(np.linalg.norm(rel))
    rows, cols = linear_sum_assignment(cost)
    return {truth[r].id: int(c) for r, c in zip(rows, cols) if cost[r, c] < 1e6}


def look_at_pile(plant, view_offset: float) -> None:
    """Slew so the pile lies view_offset rad left of the boom: the camera (left of the boom) sees
    it past the hanging grapple, as an operator would look at a pile before loading it."""
    centre = np.mean([log.position for log in plant.logs()], axis=0)
    bearing = math.atan2(centre[1], centre[0] - SLEW_AXIS_X)
    plant.move_joints({"slew": bearing - view_offset}, duration_s=2.0, settle_s=1.5)


def evaluate_scene(plant, crane, body, source, settings, config, attempt, seed, view_offset):
    scene = table43_scene(config, attempt, seed)
    plant.reset(scene, seed * 1000 + config * 10 + attempt)
    look_at_pile(plant, view_offset)
    frame = plant.render_crane_camera()
    truth = plant.logs()
    joints = plant.encoder_joints()
    position, rotation = camera_pose(crane, joints["slew"])
    started = time.perf_counter()
    out = perceive(rgbd_message(frame, plant.time), position, rotation, source, settings,
                   lambda pts: body.inside(pts, joints))
    elapsed = time.perf_counter() - started
    visible = visible_fractions(frame, truth)
    matched = match(truth, out.logs)
    rows = []
    for log in truth:
        axis = log.rotation[:, 0]
        row = {"config": config, "attempt": attempt, "log": log.id, "visible": round(visible[log.id], 4),
               "length": log.length, "diameter": log.diameter, "matched": log.id in matched}
        if log.id in matched:
            e = out.logs[matched[log.id]]
            c = np.array([e.pose.position.x, e.pose.position.y, e.pose.position.z])
            row.update(centroid_m=float(np.linalg.norm(c - log.position)),
                       yaw_deg=yaw_error_deg(e.yaw, math.atan2(axis[1], axis[0])),
                       length_m=abs(e.length - log.length), diameter_m=abs(e.diameter - log.diameter),
                       confidence=e.confidence, visible_estimate=e.visible_fraction)
        rows.append(row)
    false_positives = len(out.logs) - len(matched)
    return rows, false_positives, elapsed


def distribution(values) -> dict:
    v = np.asarray(values, dtype=float)
    if len(v) == 0:
        return {"n": 0}
    q = np.percentile(v, [50, 75, 90, 95])
    return {"n": int(len(v)), "median": float(q[0]), "p75": float(q[1]), "p90": float(q[2]),
            "p95": float(q[3]), "max": float(v.max()), "mean": float(v.mean())}


def summarise(rows, false_positives, times) -> dict:
    eligible = [r for r in rows if r["visible"] >= HALF_VISIBLE]
    hits = [r for r in eligible if r["matched"]]
    partial = [r for r in rows if 0.05 <= r["visible"] < HALF_VISIBLE]
    summary = {
        "scenes": len(times), "true_logs": len(rows), "half_visible_logs": len(eligible),
        "recall": len(hits) / len(eligible) if eligible else float("nan"),
        "partial_logs_reported": f"{sum(r['matched'] for r in partial)}/{len(partial)}",
        "false_positives": int(false_positives),
        "perception_ms": distribution(np.array(times) * 1e3),
    }
    for key in ("centroid_m", "yaw_deg", "length_m", "diameter_m"):
        summary[key] = distribution([r[key] for r in hits])
    return summary


def write_results(out_dir: Path, rows, summary, per_config, args) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "results.json").write_text(json.dumps(
        {"args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()}, "floors": FLOORS, "summary": summary, "per_config": per_config, "logs": rows},
        indent=1))
    ok = lambda value, floor, low=True: "met" if (value <= floor if low else value >= floor) else "**not met**"
    lines = [
        "# Perception evaluation (issue 4)", "",
        f"`python -m sim.eval_perception --attempts {args.attempts} --width {args.width} "
        f"--height {args.height} --seed {args.seed}`: Table 4.3 configurations x {args.attempts} random "
        f"placements in the pybullet plant, crane camera {args.width}x{args.height}, mask source "
        f"`{args.mask_source}`, crane slewed so the pile is {args.view_offset} rad left of the boom.", "",
        f"{summary['scenes']} scenes, {summary['true_logs']} logs, {summary['half_visible_logs']} at least "
        f"half visible; {summary['false_positives']} reported logs matched no true log; partly seen logs "
        f"(5-50 % visible) reported: {summary['partial_logs_reported']}.", "",
        "| measure (logs >= 50 % visible) | floor | median | p75 | p90 | p95 | max | |",
        "|---|---|---|---|---|---|---|---|",
        f"| recall | >= {FLOORS['recall']:.0%} | {summary['recall']:.1%} | | | | | "
        f"{ok(summary['recall'], FLOORS['recall'], low=False)} |",
    ]
    units = {"centroid_m": ("centroid error, cm", 100), "yaw_deg": ("yaw error, deg", 1),
             "length_m": ("length error, cm", 100), "diameter_m": ("diameter error, cm", 100)}
    for key, (label, scale) in units.items():
        d = summary[key]
        if d["n"] == 0:
            continue
        lines.append(f"| {label} | <= {FLOORS[key] * scale:g} | {d['median'] * scale:.2f} | {d['p75'] * scale:.2f} "
                     f"| {d['p90'] * scale:.2f} | {d['p95'] * scale:.2f} | {d['max'] * scale:.2f} | "
                     f"{ok(d['median'], FLOORS[key])} |")
    t = summary["perception_ms"]
    lines += ["", f"Perception time per frame (this machine, inside the evaluation): median {t['median']:.0f} ms, "
                  f"p95 {t['p95']:.0f} ms.", "",
              "| config | logs | >= 50 % visible | recall | median centroid cm | median yaw deg | "
              "median length cm | median diameter cm |", "|---|---|---|---|---|---|---|---|"]
    for c in per_config:
        lines.append(f"| {c['config']} | {c['true_logs']} | {c['half_visible_logs']} | {c['recall']:.0%} | "
                     f"{c['centroid_m'].get('median', float('nan')) * 100:.1f} | {c['yaw_deg'].get('median', float('nan')):.2f} | "
                     f"{c['length_m'].get('median', float('nan')) * 100:.1f} | "
                     f"{c['diameter_m'].get('median', float('nan')) * 100:.2f} |")
    lines += ["", "![error distributions](errors.png)", ""]
    (out_dir / "summary.md").write_text("\n".join(lines))
    plot(out_dir / "errors.png", rows)


def plot(path: Path, rows) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    hits = [r for r in rows if r["visible"] >= HALF_VISIBLE and r["matched"]]
    fig, axes = plt.subplots(1, 5, figsize=(22, 4))
    panels = [("centroid_m", 100, "centroid error (cm)"), ("yaw_deg", 1, "yaw error (deg)"),
              ("length_m", 100, "length error (cm)"), ("diameter_m", 100, "diameter error (cm)")]
    for ax, (key, scale, label) in zip(axes, panels):
        v = np.array([r[key] for r in hits]) * scale
        ax.hist(v, bins=30, color="tab:blue")
        ax.axvline(FLOORS[key] * scale, color="tab:red", ls="--", label="floor (median)")
        ax.axvline(np.median(v), color="k", label=f"median {np.median(v):.2f}")
        ax.set_xlabel(label)
        ax.legend()
    ax = axes[4]
    seen = [r for r in rows if r["matched"]]
    ax.scatter([r["visible"] for r in seen], [r["confidence"] for r in seen], s=10, label="reported")
    missed = [r["visible"] for r in rows if not r["matched"]]
    ax.scatter(missed, np.zeros(len(missed)), s=14, marker="x", color="tab:red", label="not reported")
    ax.set_xlabel("true visible fraction")
    ax.set_ylabel("confidence")
    ax.legend()
    fig.suptitle(f"perception errors over {len(hits)} logs at least half visible")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def perception_settings(preset: str, mask_source: str = "geometric", onnx_model: str = "") -> Settings:
    """Perception's settings for a camera preset: told the camera's nominal noise (its
    datasheet, not a run's noise scale); an ONNX source defaults to the shipped segmenter."""
    nominal = StereoModel.preset(preset).disparity_sigma_px if preset != "ideal" else 0.0
    return Settings(mask_source=mask_source, onnx_model=onnx_model or str(SHIPPED_SEGMENTER),
                    disparity_sigma_px=nominal)


def run(args, preset: str, scale: float) -> tuple[list, dict, list]:
    """Every configuration's placements under one camera model: rows, summary, per config."""
    settings = perception_settings(preset, args.mask_source, args.onnx_model)
    source = make_mask_source(settings)
    cameras = CameraSettings(width=args.width, height=args.height, preset=preset, noise_scale=scale)
    plant = Plant(PlantSettings(seed=args.seed), cameras)
    crane = CraneModel()
    body = CraneBody(crane)
    rows, false_positives, times, per_config = [], 0, [], []
    try:
        for config in tqdm(args.configs, desc=f"configurations ({preset}, scale {scale:g})"):
            config_rows, config_fp, config_times = [], 0, []
            for attempt in range(args.attempts):
                r, fp, t = evaluate_scene(plant, crane, body, source, settings, config, attempt, args.seed,
                                          args.view_offset)
                config_rows += r
                config_fp += fp
                config_times.append(t)
            per_config.append({"config": config, **summarise(config_rows, config_fp, config_times)})
            rows += config_rows
            false_positives += config_fp
            times += config_times
    finally:
        plant.close()
    return rows, summarise(rows, false_positives, times), per_config


def write_sensitivity(out_dir: Path, summaries: dict[float, dict], args, suffix: str = "") -> None:
    """Recall and median errors against the zed2i noise scale: a table and a plot."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / f"sensitivity{suffix}.json").write_text(json.dumps({str(k): v for k, v in summaries.items()}, indent=1))
    median = lambda s, key: s[key].get("median", float("nan"))
    lines = ["# Perception against stereo noise (issue 15)", "",
             f"`python -m sim.eval_perception --preset zed2i --noise-scale {args.noise_scale} --attempts "
             f"{args.attempts} --width {args.width} --height {args.height} --seed {args.seed} --mask-source "
             f"{args.mask_source}`; scale 0 is the "
             f"ideal render, 1 the ZED 2i model of cameras/stereo.py.", "",
             "| scale | recall (half visible) | false positives | centroid cm | yaw deg | length cm | diameter cm |",
             "|---|---|---|---|---|---|---|"]
    for scale, s in summaries.items():
        lines.append(f"| {scale:g} | {s['recall']:.1%} | {s['false_positives']} | {100 * median(s, 'centroid_m'):.1f} | "
                     f"{median(s, 'yaw_deg'):.2f} | {100 * median(s, 'length_m'):.1f} | {100 * median(s, 'diameter_m'):.1f} |")
    (out_dir / f"sensitivity{suffix}.md").write_text("\n".join(lines) + "\n")
    scales = list(summaries)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    axes[0].plot(scales, [100 * summaries[k]["recall"] for k in scales], "o-")
    axes[0].axhline(95, ls="--", c="grey")
    axes[0].set(xlabel="noise scale", ylabel="recall of half-visible logs, %", title="recall")
    for key, unit, floor in (("centroid_m", 100, 5), ("length_m", 100, 10), ("diameter_m", 100, 2)):
        axes[1].plot(scales, [unit * median(summaries[k], key) for k in scales], "o-", label=f"{key[:-2]} (floor {floor} cm)")
    axes[1].plot(scales, [median(summaries[k], "yaw_deg") for k in scales], "o-", label="yaw, deg (floor 3)")
    axes[1].set(xlabel="noise scale", ylabel="median error, cm / deg", yscale="log", title="median errors")
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out_dir / f"sensitivity{suffix}.png", dpi=90)
    plt.close(fig)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--configs", type=int, nargs="*", default=list(range(1, 13)))
    parser.add_argument("--attempts", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--height", type=int, default=720)
    parser.add_argument("--view-offset", type=float, default=0.35,
                        help="slew so the pile is this far (rad) left of the boom")
    parser.add_argument("--mask-source", choices=["geometric", "onnx"], default="geometric")
    parser.add_argument("--onnx-model", default="")
    parser.add_argument("--preset", choices=list(PRESETS), default="ideal", help="the cameras' model")
    parser.add_argument("--noise-scale", default="1",
                        help="zed2i noise scale, or a comma list for a sensitivity sweep (0,1,2,4)")
    parser.add_argument("--out", type=Path, default=ROOT / "sim" / "results" / "perception")
    args = parser.parse_args(argv)
    try:
        scales = [float(v) for v in args.noise_scale.split(",")]
    except ValueError:
        parser.error(f"--noise-scale: expected numbers separated by commas, got {args.noise_scale!r}")
    suffix = "" if args.mask_source == "geometric" else f"_{args.mask_source}"
    if len(scales) > 1:
        summaries = {}
        for scale in scales:
            rows, summaries[scale], per_config = run(args, "zed2i", scale)
            write_results(args.out / f"zed2i_scale{scale:g}{suffix}", rows, summaries[scale], per_config, args)
        write_sensitivity(args.out, summaries, args, suffix)
        print((args.out / f"sensitivity{suffix}.md").read_text())
        return summaries
    rows, summary, per_config = run(args, args.preset, scales[0])
    out = (args.out if args.preset == "ideal" and not suffix
           else args.out / f"{args.preset}_scale{scales[0]:g}{suffix}")
    write_results(out, rows, summary, per_config, args)
    print((out / "summary.md").read_text())
    return summary


if __name__ == "__main__":
    main()
