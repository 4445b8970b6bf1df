"""Train the log segmenter on plant frames and export it to ONNX for the perception service.

    nice -n 10 python -m sim.segmentation_dataset --count 800 --seed 100 --out data/segmentation/train.npz
    nice -n 10 python -m sim.segmentation_dataset --count 600 --seed 101 --width 1280 --height 720 \
        --out data/segmentation/train720.npz
    python -m models.segmentation.train --data data/segmentation/train.npz data/segmentation/train720.npz

The last 10 % of the frames are held out. Training sees random crops, most of them centred on a log
(logs are about 1 % of a frame's pixels), with colour randomisation on top of the plant's (exposure,
white balance, contrast, sensor noise) and mirror images. Targets from the instance ids
(instances.py): log or not, and the core score. Loss: binary cross-entropy of P(log) (log pixels
weighted LOG_WEIGHT) plus that of the core score on log pixels. The held-out frames are scored
whole every `--eval-every` steps: the log pixels' IoU, and the share of true logs (of at least 30
pixels) that one predicted instance covers at IoU >= 0.5; the best step's weights are kept and
exported (`weights/logseg.onnx`, `weights/logseg.pt`), with the curves in `results/training.png`
and the figures in `results/training.json`.
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F
from tqdm import tqdm

from .instances import core_target, instances_from_outputs
from .net import Exported, LogSegmenter, parameters

HERE = Path(__file__).resolve().parent
WEIGHTS = HERE / "weights"
RESULTS = HERE / "results"
LOG_WEIGHT = 2.0
MIN_INSTANCE_PX = 30
MULTIPLE = 8   # three poolings


def load(path: Path) -> dict[str, np.ndarray]:
    """The dataset of sim.segmentation_dataset, with the core score of every frame added."""
    if not path.is_file():
        raise SystemExit(f"{path}: no such dataset (make one with python -m sim.segmentation_dataset)")
    data = dict(np.load(path))
    missing = {"rgb", "depth", "instances"} - set(data)
    if missing:
        raise SystemExit(f"{path}: missing arrays {sorted(missing)}")
    n, h, w = data["instances"].shape
    if data["rgb"].shape != (n, h, w, 3) or data["depth"].shape != (n, h, w):
        raise SystemExit(f"{path}: rgb {data['rgb'].shape}, depth {data['depth'].shape} and instances "
                         f"{data['instances'].shape} do not match")
    if h % MULTIPLE or w % MULTIPLE:
        raise SystemExit(f"{path}: frames {w}x{h} must be multiples of {MULTIPLE}")
    data["core"] = np.stack([core_target(i) for i in data["instances"]])
    return data


def tensors(rgb: np.ndarray, depth: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    image = torch.from_numpy(np.ascontiguousarray(rgb)).permute(0, 3, 1, 2).float() / 255.0
    return image, torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32))[:, None]


def crops(datasets: list[dict], frames: list[np.ndarray], size: int, batch: int, rng: np.random.Generator):
    """A batch of crops, each from a dataset drawn at random (one per resolution: the same log is
    wider in pixels at 1280x720), 80 % centred near a log pixel, with colour randomisation and
    mirrors."""
    rgb = np.zeros((batch, size, size, 3), np.float32)
    depth = np.zeros((batch, size, size), np.float32)
    log = np.zeros((batch, size, size), np.float32)
    core = np.zeros((batch, size, size), np.float32)
    for b in range(batch):
        k = int(rng.integers(len(datasets)))
        data = datasets[k]
        _, h, w = data["instances"].shape
        i = int(rng.choice(frames[k]))
        logs = np.flatnonzero(data["instances"][i].ravel())
        if len(logs) and rng.random() < 0.8:
            y, x = divmod(int(rng.choice(logs)), w)
            y0 = int(np.clip(y - size // 2 + rng.integers(-size // 4, size // 4 + 1), 0, h - size))
            x0 = int(np.clip(x - size // 2 + rng.integers(-size // 4, size // 4 + 1), 0, w - size))
        else:
            y0, x0 = int(rng.integers(0, h - size + 1)), int(rng.integers(0, w - size + 1))
        window = (i, slice(y0, y0 + size), slice(x0, x0 + size))
        image = data["rgb"][window].astype(np.float32)
        gain = rng.uniform(0.7, 1.3) * rng.uniform(0.9, 1.1, 3)
        mean = image.mean()
        image = (image - mean) * rng.uniform(0.8, 1.2) + mean
        image = image * gain + rng.normal(0.0, rng.uniform(0, 4), image.shape)
        rgb[b] = np.clip(image, 0, 255)
        depth[b] = data["depth"][window]
        log[b], core[b] = data["instances"][window] > 0, data["core"][window]
        if rng.random() < 0.5:
            rgb[b], depth[b], log[b], core[b] = rgb[b, :, ::-1], depth[b, :, ::-1], log[b, :, ::-1], core[b, :, ::-1]
    image = torch.from_numpy(rgb).permute(0, 3, 1, 2) / 255.0
    return image, torch.from_numpy(depth)[:, None], torch.from_numpy(log), torch.from_numpy(core)


def loss_of(logits: torch.Tensor, log: torch.Tensor, core: torch.Tensor) -> torch.Tensor:
    weight = 1.0 + (LOG_WEIGHT - 1.0) * log
    log_loss = F.binary_cross_entropy_with_logits(logits[:, 0], log, weight=weight)
    core_loss = (F.binary_cross_entropy_with_logits(logits[:, 1], core, reduction="none") * log).sum()
    return log_loss + core_loss / log.sum().clamp(min=1.0)


def evaluate(net: LogSegmenter, datasets: list[dict], frames: list[np.ndarray]) -> dict:
    """Whole held-out frames: the log pixels' IoU, and the share of true logs (>= MIN_INSTANCE_PX
    pixels) that one predicted instance covers at IoU >= 0.5."""
    net.eval()
    inter = union = found = logs = 0
    with torch.no_grad():
        for data, i in ((d, i) for d, f in zip(datasets, frames) for i in f):
            image, depth = tensors(data["rgb"][i:i + 1], data["depth"][i:i + 1])
            out = torch.sigmoid(net(image, depth))[0].numpy()
            truth = data["instances"][i]
            pred = out[0] > 0.5
            inter += (pred & (truth > 0)).sum()
            union += (pred | (truth > 0)).sum()
            labels = instances_from_outputs(out[0], out[1], np.ones(truth.shape, bool))
            for value in np.unique(truth[truth > 0]):
                mask = truth == value
                if mask.sum() < MIN_INSTANCE_PX:
                    continue
                logs += 1
                ids, counts = np.unique(labels[mask & (labels >= 0)], return_counts=True)
                if len(ids):
                    best = labels == ids[np.argmax(counts)]
                    found += (best & mask).sum() / (best | mask).sum() >= 0.5
    net.train()
    return {"log_iou": float(inter / max(union, 1)), "instances_found": float(found / max(logs, 1))}


def export(net: LogSegmenter, path: Path, height: int, width: int) -> None:
    net.eval()
    model = Exported(net)
    image, depth = torch.zeros(1, 3, height, width), torch.zeros(1, 1, height, width)
    dims = {2: "height", 3: "width"}
    torch.onnx.export(model, (image, depth), str(path), input_names=["image", "depth"], output_names=["log_core"],
                      dynamic_axes={"image": dims, "depth": dims, "log_core": dims}, opset_version=17,
                      dynamo=False)


def plot(history: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    steps = [h["step"] for h in history]
    axes[0].plot(steps, [h["train_loss"] for h in history])
    axes[0].set(xlabel="step", ylabel="loss (train crops)", yscale="log")
    for key in ("log_iou", "instances_found"):
        axes[1].plot(steps, [h[key] for h in history], label=key.replace("_", " "))
    axes[1].set(xlabel="step", ylabel="held-out frames", ylim=(0, 1))
    axes[1].legend()
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle("log segmenter training")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, nargs="+", required=True,
                        help="one or more datasets (e.g. one at 640x360 and one at 1280x720)")
    parser.add_argument("--steps", type=int, default=3500)
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--crop", type=int, default=160)
    parser.add_argument("--lr", type=float, default=2e-3)
    parser.add_argument("--eval-every", type=int, default=500)
    parser.add_argument("--eval-frames", type=int, default=30, help="held-out frames scored at each evaluation")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--init", type=Path, help="start from these weights (.pt) instead of random ones")
    parser.add_argument("--out", type=Path, default=WEIGHTS)
    args = parser.parse_args(argv)
    if args.crop % MULTIPLE:
        parser.error(f"--crop must be a multiple of {MULTIPLE}")
    if args.init is not None and not args.init.is_file():
        parser.error(f"--init {args.init}: no such weights file")
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    datasets = [load(path) for path in args.data]
    for path, d in zip(args.data, datasets):
        if min(d["instances"].shape[1:]) < args.crop:
            parser.error(f"{path}: frames {d['instances'].shape[2]}x{d['instances'].shape[1]} are smaller "
                         f"than --crop {args.crop}")
    held = [max(1, len(d["instances"]) // 10) for d in datasets]
    train_frames = [np.arange(len(d["instances"]) - k) for d, k in zip(datasets, held)]
    val_frames = [np.arange(len(d["instances"]) - k, len(d["instances"]))[:args.eval_frames] for d, k in zip(datasets, held)]
    net = LogSegmenter()
    if args.init is not None:
        net.load_state_dict(torch.load(args.init))
    optimiser = torch.optim.Adam(net.parameters(), lr=args.lr)
    schedule = torch.optim.lr_scheduler.LambdaLR(
        optimiser, lambda step: 0.5 * (1 + math.cos(math.pi * min(step, args.steps) / args.steps)))
    history, best, losses = [], None, []
    started = time.time()
    args.out.mkdir(parents=True, exist_ok=True)
    for step in tqdm(range(1, args.steps + 1), desc="log segmenter"):
        image, depth, log, core = crops(datasets, train_frames, args.crop, args.batch, rng)
        loss = loss_of(net(image, depth), log, core)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        schedule.step()
        losses.append(float(loss))
        if step % args.eval_every == 0 or step == args.steps:
            row = {"step": step, "train_loss": float(np.mean(losses)),
                   **evaluate(net, datasets, val_frames), "minutes": round((time.time() - started) / 60, 1)}
            losses = []
            history.append(row)
            tqdm.write(json.dumps(row))
            score = row["log_iou"] + row["instances_found"]
            if best is None or score > best[0]:
                best = (score, row)
                torch.save(net.state_dict(), args.out / "logseg.pt")
    net.load_state_dict(torch.load(args.out / "logseg.pt"))
    _, h, w = datasets[0]["instances"].shape
    export(net, args.out / "logseg.onnx", h, w)
    RESULTS.mkdir(parents=True, exist_ok=True)
    summary = {"data": [str(p) for p in args.data], "frames": [len(d["instances"]) for d in datasets],
               "held_out": held, "sizes": [list(d["instances"].shape[:0:-1]) for d in datasets],
               "parameters": parameters(net), "args": {k: str(v) for k, v in vars(args).items()},
               "best": best[1], "history": history}
    (RESULTS / "training.json").write_text(json.dumps(summary, indent=1))
    plot(history, RESULTS / "training.png")
    print(f"best step {best[1]['step']}: log IoU {best[1]['log_iou']:.3f}, instances found "
          f"{best[1]['instances_found']:.1%} -> {args.out / 'logseg.onnx'}")
    return summary


if __name__ == "__main__":
    main()
