"""Training the three parts separately (thesis 5.3.3); the best validation epoch is kept.

    python -m models.counting.train unet --data data/counting/train.npz [--depth-only]
    python -m models.counting.train masks --data data/counting/train.npz   # U-Net predictions
    python -m models.counting.train counting --data data/counting/train.npz
    python -m models.counting.train opening --data data/counting/train.npz

Losses: pixel-wise cross-entropy (5.1), cross-entropy (5.2), MSE on the [0, 1] opening (5.3);
Adam, lr 1e-3 (the thesis used 5e-4 for the opening). The branches train on the masks the
trained RGB-D U-Net predicts, as in the thesis. Curves: models/counting/results/*.png.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F
from torch.utils.data import DataLoader
from tqdm import tqdm

from . import dataset
from .branch import COUNT_CLASSES, counting_branch, opening_branch
from .inputs import OPENING_MAX_CM, OPENING_MIN_CM, unet_input
from .pipeline import WEIGHTS_DIR, load_network, save_network
from .unet import CLASSES, WIDTHS, UNet

RESULTS_DIR = Path(__file__).parent / "results"


def confusion(pred: torch.Tensor, truth: torch.Tensor, classes: int) -> np.ndarray:
    idx = truth.reshape(-1) * classes + pred.reshape(-1)
    return torch.bincount(idx, minlength=classes * classes).reshape(classes, classes).numpy()


def mean_iou(conf: np.ndarray) -> tuple[float, list[float]]:
    inter = np.diag(conf).astype(float)
    union = conf.sum(0) + conf.sum(1) - inter
    ious = [float(i / u) if u else float("nan") for i, u in zip(inter, union)]
    return float(np.nanmean(ious)), ious


def plot(history: list[dict], keys: list[tuple[str, str]], title: str, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, len(keys), figsize=(5 * len(keys), 3.6), squeeze=False)
    epochs = [h["epoch"] for h in history]
    for ax, (metric, label) in zip(axes[0], keys):
        for split in ("train", "val"):
            name = f"{split}_{metric}"
            if name in history[0]:
                ax.plot(epochs, [h[name] for h in history], label=split)
        ax.set_xlabel("epoch")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fit(net, loaders, step, epochs: int, lr: float, name: str, out: Path, meta: dict,
        cosine: bool = False):
    """Generic loop; `step(net, batch)` returns (loss, metrics dict). Keeps the min-val-loss epoch.
    `cosine`: the learning rate falls from `lr` to 0 over the epochs (a second, fine-tuning stage)."""
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(opt, epochs) if cosine else None
    history, best = [], None
    for epoch in range(1, epochs + 1):
        row = {"epoch": epoch, "lr": opt.param_groups[0]["lr"]}
        for split, loader in loaders.items():
            net.train(split == "train")
            totals, n = {}, 0
            with torch.set_grad_enabled(split == "train"):
                for batch in tqdm(loader, desc=f"{name} {epoch}/{epochs} {split}", leave=False):
                    loss, metrics = step(net, batch)
                    if split == "train":
                        opt.zero_grad()
                        loss.backward()
                        opt.step()
                    size = len(batch[0])
                    n += size
                    for k, v in {"loss": float(loss), **metrics}.items():
                        totals[k] = totals.get(k, 0.0) + v * size
            row.update({f"{split}_{k}": v / n for k, v in totals.items()})
        if schedule:
            schedule.step()
        history.append(row)
        mark = ""
        if best is None or row["val_loss"] < best["val_loss"]:
            best = row
            save_network(out, net, **meta, epoch=epoch)
            mark = " *"
        print(json.dumps(row) + mark, flush=True)
    return history, best


def train_unet(args):
    arrays = dataset.load(args.data)
    train_idx, val_idx = dataset.split(len(arrays["count"]), seed=args.seed)
    if args.limit:
        train_idx = train_idx[: args.limit]
    depth_only = args.depth_only
    loaders = {
        "train": DataLoader(dataset.SegmentationSet(arrays, train_idx, depth_only, augment=True, seed=args.seed),
                            batch_size=args.batch, shuffle=True),
        "val": DataLoader(dataset.SegmentationSet(arrays, val_idx, depth_only), batch_size=32),
    }
    torch.manual_seed(args.seed)
    net = UNet(in_channels=1 if depth_only else 4)
    if args.init:
        warm_start(net, load_network(args.init))
    name = "unet_depth" if depth_only else "unet_rgbd"

    def step(net, batch):
        x, y = batch
        logits = net(x)
        loss = F.cross_entropy(logits, y)
        miou, _ = mean_iou(confusion(logits.argmax(1), y, CLASSES))
        return loss, {"miou": miou}

    out = args.weights / f"{name}.pt"
    history, best = fit(net, loaders, step, args.epochs, args.lr, name, out,
                        {"kind": "unet", "in_channels": net.in_channels, "widths": list(WIDTHS)},
                        args.cosine)
    # Per-class IoU of the kept epoch over the whole validation split.
    net = load_network(out)
    conf = np.zeros((CLASSES, CLASSES), np.int64)
    with torch.inference_mode():
        for x, y in loaders["val"]:
            conf += confusion(net(x).argmax(1), y, CLASSES)
    miou, ious = mean_iou(conf)
    summary = {"network": name, "best_epoch": best["epoch"], "val_loss": best["val_loss"],
               "val_miou": miou, "val_iou_background_grapple_logs": ious,
               "train_images": len(train_idx), "val_images": len(val_idx),
               "init": str(args.init) if args.init else "random", "history": history}
    finish(args.results, summary, name, [("loss", "cross-entropy"), ("miou", "mIoU")],
           f"{name}: U-Net ({'depth only' if depth_only else 'RGB-D'})")


def warm_start(net: UNet, source: UNet) -> None:
    """Copy a trained U-Net's weights; a depth-only source gives the depth input channel its
    first convolution and the colour channels start at zero (the net starts as the depth one)."""
    state = source.state_dict()
    first = "down.0.0.weight"
    if state[first].shape[1] != net.in_channels:
        if state[first].shape[1] != 1:
            raise ValueError("can only widen a depth-only U-Net's input")
        weight = torch.zeros_like(net.state_dict()[first])
        weight[:, -1:] = state[first]
        state = {**state, first: weight}
    net.load_state_dict(state)


def predict_masks(args):
    arrays = dataset.load(args.data)
    net = load_network(args.weights / args.unet)
    depth_only = net.in_channels == 1
    n = len(arrays["count"])
    predicted = np.zeros(arrays["labels"].shape, np.uint8)
    with torch.inference_mode():
        for start in tqdm(range(0, n, 32), desc="U-Net masks"):
            stop = min(n, start + 32)
            x = np.stack([unet_input(None if depth_only else arrays["rgb"][j], arrays["depth"][j])
                          for j in range(start, stop)])
            predicted[start:stop] = net(torch.from_numpy(x)).argmax(1).numpy()
    path = masks_path(args.data, args.unet)
    np.savez_compressed(path, predicted=predicted)
    agree = float((predicted == arrays["labels"]).mean())
    print(f"wrote {path}: pixel agreement with truth {agree:.4f}")


def masks_path(data: Path, unet_file: str) -> Path:
    return data.with_name(f"{data.stem}.masks_{Path(unet_file).stem}.npz")


def train_branch(args, target: str):
    arrays = dataset.load(args.data)
    if args.true_masks:
        masks = arrays["labels"]
    else:
        with np.load(masks_path(args.data, args.unet)) as m:
            masks = m["predicted"]
    train_idx, val_idx = dataset.split(len(arrays["count"]), seed=args.seed)
    kind = "count" if target == "counting" else "opening"
    loaders = {
        "train": DataLoader(dataset.BranchSet(arrays, train_idx, kind, masks, augment=True, seed=args.seed),
                            batch_size=args.batch, shuffle=True),
        "val": DataLoader(dataset.BranchSet(arrays, val_idx, kind, masks), batch_size=64),
    }
    torch.manual_seed(args.seed)
    net = counting_branch(args.classes) if target == "counting" else opening_branch()
    if args.init:
        warm_start_branch(net, load_network(args.init))
    if args.no_dropout:
        # Dropout before a regression output leaves eval-mode outputs biased (variance shift).
        for module in net.modules():
            if isinstance(module, torch.nn.Dropout):
                module.p = 0.0
    span = OPENING_MAX_CM - OPENING_MIN_CM

    def step(net, batch):
        image, distance, y = batch
        out = net(image, distance)
        if target == "counting":
            loss = F.cross_entropy(out, y)
            return loss, {"accuracy": float((out.argmax(1) == y).float().mean())}
        err = out[:, 0] - y
        loss = (err ** 2).mean()
        return loss, {"rmse_cm": float(loss.detach().sqrt()) * span}

    out = args.weights / f"{target}.pt"
    meta = {"kind": target, **({"classes": net.outputs} if target == "counting" else {})}
    history, best = fit(net, loaders, step, args.epochs, args.lr, target, out, meta, args.cosine)
    metric = ("accuracy", "accuracy") if target == "counting" else ("rmse_cm", "RMSE (cm)")
    summary = {"network": target, "best_epoch": best["epoch"], "val_loss": best["val_loss"],
               f"val_{metric[0]}": best[f"val_{metric[0]}"],
               "masks": "true" if args.true_masks else f"predicted by {args.unet}",
               "init": str(args.init) if args.init else "random", "lr": args.lr, "cosine": args.cosine,
               "dropout": not args.no_dropout,
               "train_images": len(train_idx), "val_images": len(val_idx), "history": history}
    finish(args.results, summary, target, [("loss", "loss"), metric], f"{target} branch")


def warm_start_branch(net, source) -> None:
    """Every weight of `source` whose shape fits `net`: a counting branch with more classes keeps
    the features and the first dense layer and starts its last layer afresh."""
    own = net.state_dict()
    fits = {k: v for k, v in source.state_dict().items() if k in own and own[k].shape == v.shape}
    own.update(fits)
    net.load_state_dict(own)
    fresh = sorted(set(own) - set(fits))
    if fresh:
        print(f"warm start: {len(fits)} tensors kept, new: {fresh}")


def finish(results: Path, summary: dict, name: str, keys, title: str) -> None:
    results.mkdir(parents=True, exist_ok=True)
    (results / f"{name}.json").write_text(json.dumps(summary, indent=1))
    plot(summary["history"], keys, title, results / f"{name}_curves.png")
    print(json.dumps({k: v for k, v in summary.items() if k != "history"}))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("part", choices=("unet", "masks", "counting", "opening"))
    p.add_argument("--data", type=Path, default=Path("data/counting/train.npz"))
    p.add_argument("--weights", type=Path, default=WEIGHTS_DIR)
    p.add_argument("--results", type=Path, default=RESULTS_DIR, help="where the curves and summaries go")
    p.add_argument("--unet", default="unet_rgbd.pt", help="U-Net whose masks the branches train on")
    p.add_argument("--depth-only", action="store_true", help="1-channel U-Net (thesis 6.2)")
    p.add_argument("--init", type=Path, help="start from these weights (a depth-only U-Net widens to RGB-D)")
    p.add_argument("--no-dropout", action="store_true", help="branches: train without dropout")
    p.add_argument("--cosine", action="store_true", help="cosine learning-rate decay to 0 over the epochs")
    p.add_argument("--true-masks", action="store_true", help="branches on truth masks instead")
    p.add_argument("--classes", type=int, default=COUNT_CLASSES, help="counting: 0..classes-1 logs")
    p.add_argument("--epochs", type=int, default=12)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--limit", type=int, default=0, help="U-Net: use only this many training images")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    args.weights.mkdir(parents=True, exist_ok=True)
    if args.part == "unet":
        train_unet(args)
    elif args.part == "masks":
        predict_masks(args)
    else:
        train_branch(args, args.part)


if __name__ == "__main__":
    main()
