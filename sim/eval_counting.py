"""Evaluation of the counting pipeline in the plant (thesis 5.4.1, Tables 5.1 and 5.2).

    python -m sim.eval_counting table51      # 600 grapple positions: opening RMSE/MAE, count accuracy
    python -m sim.eval_counting table52      # 5 plant-driven loading cycles: true vs counted logs
    python -m sim.eval_counting verify       # loads grasped from piles, seen as the yard's verify sees them
    python -m sim.eval_counting frames --data A.npz [B.npz ...] --name NAME   # any grapple frames with truth

table51 follows the thesis protocol (300 empty with random openings, 100 each with 1, 2, 3 logs,
grapple facing the camera, still), on plant samples drawn with seeds the training set never used;
it also runs the same protocol with the grapple turned away and swinging (the 6.2 future work)
and the depth-only U-Net. table52 is run in-process (the loading stack of issue 6 is not used):
each cycle is a random 3-pile scene; the plant grasps the topmost remaining log along its axis,
lifts, carries the load to the bunk, turns the grapple to face the camera there, and the
pipeline counts the load just before the tongs open; the truth is the plant's held-log count.
verify counts loads that the plant grasped from random piles (scene seeds 9000 up; training uses
1000-8999), each turned where it hangs above the pile to face the camera and settled, two frames
0.4 s apart, as the yard's coordinator counts them (sim/pile_grasps.py).
frames counts any datasets of models/counting/dataset.py's format, such as the yard's own verify
frames (`sim.eval_yard --harvest`, grapple_frames.npz per yard).
Results: sim/results/counting/table51.{md,json}, table52.{md,json}, verify.{md,json}, NAME.{md,json}.
"""
from __future__ import annotations

import argparse
import functools
import hashlib
import json
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from crane import description as desc
from crane.kinematics import UnreachableError
from models.counting.pipeline import WEIGHTS_DIR, CountingPipeline
from sim.grapple_dataset import generate
from sim.pile_grasps import VERIFY_CENTRE_HEIGHT_M, VERIFY_SETTLE_S, VERIFY_TURN_S, PileLoader, on_the_ground
from sim.pile_grasps import generate as generate_grasped
from sim.plant.plant import Plant
from sim.plant.settings import PRESETS, CameraSettings, PlantSettings
from sim.scenes import SceneError, random_scene

RESULTS = Path(__file__).parent / "results" / "counting"
DATA = Path(__file__).resolve().parent.parent / "data" / "counting"
THESIS_51 = {0: (4.8, 3.1, 99), 1: (7.7, 6.1, 89), 2: (8.4, 6.4, 80), 3: (9.3, 7.5, 86)}
# A row beyond the thesis' 0..3: loads of 4 logs, 100 frames (its network had no such class).
BIG_LOADS = (4,)
THESIS_52 = [(9, 10), (12, 13), (10, 10), (9, 9), (10, 10)]


def evaluate(pipe: CountingPipeline, data: dict) -> dict:
    """Per count: opening RMSE/MAE (cm), counting accuracy; plus confusion and confidence checks."""
    n = len(data["count"])
    pred_open, pred_count, open_conf = np.zeros(n), np.zeros(n, int), np.zeros(n)
    for i in tqdm(range(n), desc="estimating", leave=False):
        est = pipe.estimate(data["rgb"][i], data["depth"][i])
        pred_open[i], pred_count[i], open_conf[i] = est.opening_cm, est.log_count, est.opening_confidence
    truth_open, truth_count = data["opening_cm"].astype(float), data["count"].astype(int)
    err = pred_open - truth_open
    rows = {}
    classes = max(pipe.count_classes, int(truth_count.max()) + 1)
    for k in range(classes):
        sel = truth_count == k
        if not sel.any():
            continue
        rows[k] = {"n": int(sel.sum()), "opening_rmse_cm": float(np.sqrt(np.mean(err[sel] ** 2))),
                   "opening_mae_cm": float(np.mean(np.abs(err[sel]))),
                   "count_accuracy_pct": float(100 * np.mean(pred_count[sel] == k))}
    confusion = np.zeros((classes, classes), int)
    np.add.at(confusion, (truth_count, pred_count), 1)
    high = open_conf >= np.median(open_conf)
    return {"per_count": rows, "confusion_truth_rows": confusion.tolist(),
            "opening_abs_err_cm_high_conf_half": float(np.mean(np.abs(err[high]))),
            "opening_abs_err_cm_low_conf_half": float(np.mean(np.abs(err[~high]))),
            "overall_count_accuracy_pct": float(100 * np.mean(pred_count == truth_count))}


def grapple_tag(*more) -> str:
    """Names cached frame sets by the grapple's geometry and whatever else made them (`more`): a
    set of another grapple, or of another pose, is not reused."""
    key = repr(desc.GRAPPLE) + (repr(more) if more else "")
    return hashlib.sha1(key.encode()).hexdigest()[:8]


def protocol_set(name: str, seed: int, cameras: tuple[str, float] = ("ideal", 1.0), **kwargs) -> dict:
    """The protocol's frames, generated once per grapple geometry and camera model (a cached set
    of another grapple would be judged against networks that never saw it)."""
    preset, scale = cameras
    model = "" if preset == "ideal" else f"-{preset}x{scale:g}"
    path = DATA / f"{name}-{grapple_tag()}{model}.npz"
    if not path.exists():
        generate(kwargs.pop("count", 600), seed, path, balanced=True, preset=preset, noise_scale=scale, **kwargs)
    return dict(np.load(path))


def grasped_set(name: str, seed: int, loads: int) -> dict:
    """Frames of loads grasped from piles at the yard's verify pose, generated once per grapple."""
    path = DATA / f"{name}{loads}-{grapple_tag(VERIFY_CENTRE_HEIGHT_M, VERIFY_TURN_S, VERIFY_SETTLE_S)}.npz"
    if not path.exists():
        generate_grasped(loads, seed, path, frames_per_load=0, verify_frames=2, pair_fraction=0.5)
    return dict(np.load(path))


def verify_table(args) -> None:
    torch.set_num_threads(args.threads)
    res = evaluate(CountingPipeline.load(args.weights), grasped_set("verify_grasped", 9000, args.loads))
    lines = ["# Counting loads grasped from piles, as the yard's verify sees them", "",
             f"`python -m sim.eval_counting verify --loads {args.loads}` with `--weights {args.weights}`: the plant grasps",
             "a log of a random 1-3-pile scene (scene seeds 9000 up, half the grasps aimed between two parallel",
             "neighbours), turns the load where it hangs to face the camera, settles, and two frames 0.4 s apart",
             "are counted (one for an empty grapple). Cameras ideal. No thesis row: its Table 5.1 stages the loads.", ""]
    write(args.out, "verify", res, lines + accuracy_lines(res))


def frames_table(args) -> None:
    from models.counting.dataset import load
    if not args.data:
        raise SystemExit("eval_counting frames: --data needs at least one .npz")
    data = functools.reduce(merged, [load(path) for path in args.data])
    torch.set_num_threads(args.threads)
    res = evaluate(CountingPipeline.load(args.weights), data)
    lines = [f"# Counting on {args.name}", "",
             f"`python -m sim.eval_counting frames --name {args.name} --weights {args.weights}` on "
             f"{', '.join(str(path) for path in args.data)}: every frame counted alone.", ""]
    write(args.out, args.name, res, lines + accuracy_lines(res))


def accuracy_lines(res: dict) -> list[str]:
    """Counting accuracy per load size, overall, and the confusion (an `evaluate` result)."""
    top = len(res["confusion_truth_rows"]) - 1
    return (["| logs | frames | counting accuracy % |", "|---|---|---|"]
            + [f"| {k} | {row['n']} | {row['count_accuracy_pct']:.1f} |" for k, row in res["per_count"].items()]
            + ["", f"Overall {res['overall_count_accuracy_pct']:.1f} %. Confusion (rows true 0..{top}, columns "
                   f"counted 0..{top}): {res['confusion_truth_rows']}."])


def merged(a: dict, b: dict) -> dict:
    return {k: np.concatenate([a[k], b[k]]) for k in a.keys() & b.keys()}


def table51(args) -> None:
    torch.set_num_threads(args.threads)
    rgbd = CountingPipeline.load(args.weights)
    depth_only = CountingPipeline.load(args.weights, "unet_depth.pt")
    cams = (args.preset, args.noise_scale)
    facing = protocol_set("table51_facing", 51, cams, facing_only=True, still=True)
    turned = protocol_set("table51_turned_swinging", 52, cams, facing_fraction=0.0, swinging_fraction=1.0)
    big = dict(count=100 * len(BIG_LOADS), loads=BIG_LOADS, empty_half=False)
    facing = merged(facing, protocol_set("table51_facing_4", 53, cams, facing_only=True, still=True, **big))
    turned = merged(turned, protocol_set("table51_turned_swinging_4", 54, cams, facing_fraction=0.0,
                                         swinging_fraction=1.0, **big))
    results = {"facing_still_rgbd": evaluate(rgbd, facing),
               "facing_still_depth_only_unet": evaluate(depth_only, facing),
               "turned_away_swinging_rgbd": evaluate(rgbd, turned)}
    lines = ["# Table 5.1 in the plant: grapple opening and log counting (700 positions each)", "",
             "Protocol: 300 empty grapples with random openings, 100 each with 1, 2, 3 held logs, at",
             "random reachable positions (the thesis' 600), and 100 with 4 held logs of 0.1-0.2 m (a",
             f"row the thesis does not have); `python -m sim.eval_counting table51{camera_args(args)}`.",
             f"Cameras: {camera_words(args)}. Thesis figures are Isaac Sim (Table 5.1).", ""]
    titles = {"facing_still_rgbd": "Grapple facing the camera, still (the thesis protocol), RGB-D U-Net",
              "facing_still_depth_only_unet": "Same frames, depth-only U-Net (thesis 6.2)",
              "turned_away_swinging_rgbd": "Grapple turned away from the camera (>= 20 deg) and swinging, RGB-D U-Net"}
    for key, res in results.items():
        lines += [f"## {titles[key]}", "",
                  "| logs | n | opening RMSE (cm) ours / thesis | opening MAE (cm) ours / thesis | counting accuracy % ours / thesis |",
                  "|---|---|---|---|---|"]
        for k, row in res["per_count"].items():
            t = THESIS_51.get(k, ("-", "-", "-"))
            lines.append(f"| {k} | {row['n']} | {row['opening_rmse_cm']:.1f} / {t[0]} | "
                         f"{row['opening_mae_cm']:.1f} / {t[1]} | {row['count_accuracy_pct']:.1f} / {t[2]} |")
        top = len(res["confusion_truth_rows"]) - 1
        lines += ["", f"Confusion (rows true 0..{top}, columns counted 0..{top}): {res['confusion_truth_rows']}; "
                  f"opening MAE in the more confident half {res['opening_abs_err_cm_high_conf_half']:.1f} cm, "
                  f"in the less confident half {res['opening_abs_err_cm_low_conf_half']:.1f} cm.", ""]
    write(args.out, "table51", results, lines)


def camera_args(args) -> str:
    return "" if args.preset == "ideal" else f" --preset {args.preset} --noise-scale {args.noise_scale:g}"


def camera_words(args) -> str:
    return ("ideal (exact depth, flat colours)" if args.preset == "ideal" else
            f"{args.preset} stereo model at noise scale {args.noise_scale:g} (cameras/README.md): depth noise, "
            f"holes, flying pixels, colour noise and exposure")


def write(out: Path, name: str, results: dict, lines: list[str]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{name}.json").write_text(json.dumps(results, indent=1))
    (out / f"{name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


# --- Table 5.2: plant-driven loading cycles ------------------------------------------------------

def count_load(loader: PileLoader, pipe: CountingPipeline, log) -> dict:
    """Grasp `log`, carry the load to the bunk facing the camera, count it, drop it."""
    plant = loader.plant
    loader.grasp_and_lift(log.position, log.rpy[2])
    count_at = loader.count_point()
    loader.move(count_at, loader.facing_yaw(count_at), 4.0, 2.0)
    truth = plant.grapple_truth()
    frame = plant.render_grapple_camera()
    est = pipe.estimate(frame.rgb, frame.depth)
    loader.drop_in_bunk()
    return {"log": log.id, "true": truth.count, "counted": est.log_count,
            "count_confidence": round(est.count_confidence, 3),
            "opening_true_cm": round(truth.opening_cm, 1),
            "opening_estimated_cm": round(est.opening_cm, 1)}


def cycle(plant: Plant, pipe: CountingPipeline, scene, max_attempts: int) -> dict:
    plant.reset(scene)
    loader, attempts, skipped = PileLoader(plant), [], set()
    for _ in tqdm(range(max_attempts), desc=scene.name, leave=False):
        logs = [log for log in on_the_ground(plant) if log.id not in skipped]
        if not logs:
            break
        target = max(logs, key=lambda log: log.position[2])
        try:
            attempts.append(count_load(loader, pipe, target))
        except UnreachableError:
            skipped.add(target.id)
            continue
        if attempts[-1]["true"] == 0:
            skipped.add(target.id)   # missed it; try the others before coming back
    return {"scene": scene.name, "logs_in_scene": len(scene.logs), "attempts": attempts,
            "true": sum(a["true"] for a in attempts), "counted": sum(a["counted"] for a in attempts)}


def table52(args) -> None:
    torch.set_num_threads(args.threads)
    pipe = CountingPipeline.load(args.weights)
    plant = Plant(PlantSettings(seed=52 + args.first_seed),
                  CameraSettings(crane_rate_hz=0, grapple_rate_hz=0, preset=args.preset, noise_scale=args.noise_scale))
    scenes, seed = [], args.first_seed
    while len(scenes) < 5:   # the first five 3-pile scenes with at least 8 logs (thesis: 9-12)
        try:
            scene = random_scene(seed, piles=(3, 3), min_gap=0.6)
            if len(scene.logs) >= 8:
                scenes.append(scene)
        except SceneError:   # no room for 3 piles: the next seed
            pass
        seed += 1
    try:
        cycles = [cycle(plant, pipe, s, args.max_attempts) for s in tqdm(scenes, desc="cycles")]
    finally:
        plant.close()
    true, counted = sum(c["true"] for c in cycles), sum(c["counted"] for c in cycles)
    error_pct = 100.0 * abs(counted - true) / max(true, 1)
    # The thesis' branch counts 0..3 (5.2); ours 0..3 and 4+: loads over 3 are reported apart.
    loads = [a for c in cycles for a in c["attempts"]]
    big = [a for a in loads if a["true"] > 3]
    true_small = sum(a["true"] for a in loads if a["true"] <= 3)
    counted_small = sum(a["counted"] for a in loads if a["true"] <= 3)
    error_small_pct = 100.0 * abs(counted_small - true_small) / max(true_small, 1)
    lines = ["# Table 5.2 in the plant: log inventory counting over 5 loading cycles", "",
             f"In-process plant-driven cycles (`python -m sim.eval_counting table52{camera_args(args)}`): grasp",
             "the topmost log, carry to the bunk, face the camera, count the load just before dropping it.",
             f"The first five 3-pile scenes of at least 8 logs from scene seed {args.first_seed} up.",
             f"Cameras: {camera_words(args)}. Thesis figures are Isaac Sim (Table 5.2).", "",
             "| cycle | scene | attempts | true logs | counted logs | thesis true / counted |", "|---|---|---|---|---|---|"]
    for i, (c, t) in enumerate(zip(cycles, THESIS_52), 1):
        lines.append(f"| {i} | {c['scene']} ({c['logs_in_scene']} logs) | {len(c['attempts'])} | "
                     f"{c['true']} | {c['counted']} | {t[0]} / {t[1]} |")
    lines += [f"| total | | {sum(len(c['attempts']) for c in cycles)} | {true} | {counted} | 50 / 52 |", "",
              f"Total count error {error_pct:.1f} % (thesis 4 %); loads counted right: "
              f"{sum(a['true'] == a['counted'] for c in cycles for a in c['attempts'])} of "
              f"{sum(len(c['attempts']) for c in cycles)}.",
              f"Loads of more than 3 logs (beyond the thesis' 0..3 classes; counted {[a['counted'] for a in big]}): {len(big)} "
              f"({[a['true'] for a in big]} logs); without them {counted_small} counted for "
              f"{true_small} true, error {error_small_pct:.1f} %."]
    write(args.out, "table52", {"cycles": cycles, "true": true, "counted": counted, "error_pct": error_pct,
                      "loads_over_3": len(big), "error_pct_loads_up_to_3": error_small_pct}, lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("table", choices=("table51", "table52", "verify", "frames"))
    ap.add_argument("--weights", type=Path, default=WEIGHTS_DIR)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--max-attempts", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=0,
                    help="table52: first scene seed tried (the training frames use 1000 up)")
    ap.add_argument("--preset", choices=PRESETS, default="ideal", help="the cameras' model ([cameras] preset)")
    ap.add_argument("--noise-scale", type=float, default=1.0, help="zed2i: multiplies every noise magnitude")
    ap.add_argument("--loads", type=int, default=200, help="verify: grasps (a set is made once and cached)")
    ap.add_argument("--data", type=Path, nargs="*", default=[], help="frames: the datasets to count")
    ap.add_argument("--name", default="frames", help="frames: the results' name")
    ap.add_argument("--out", type=Path, default=RESULTS, help="results folder (default %(default)s)")
    args = ap.parse_args(argv)
    if args.loads < 1:
        ap.error(f"--loads must be >= 1, got {args.loads}")
    if args.first_seed < 0 or args.max_attempts < 1:
        ap.error(f"--first-seed must be >= 0 and --max-attempts >= 1, got {args.first_seed}, {args.max_attempts}")
    if not args.noise_scale >= 0:
        ap.error(f"--noise-scale must be >= 0, got {args.noise_scale}")
    {"table51": table51, "table52": table52, "verify": verify_table, "frames": frames_table}[args.table](args)


if __name__ == "__main__":
    main()
