"""Train a grasp network on the generated log dataset (or a Cornell folder).

    PYTHONPATH=. nice -n 10 .venv/bin/python -m models.grasp.train --network ours \
        --data data/grasp_logs --epochs 6 --out runs/ours

Adam (lr 1e-3), summed MSE of quality, cos 2θ and sin 2θ (eq. 3.7), random rotations, zooms and
crops on every training image, a 90/10 split (or --folds K for K-fold cross-validation), a
checkpoint per epoch, tqdm progress and training curves (curves.png) in --out.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from .dataset import augment, draw_maps, normalise_depth
from .inference import NETWORKS, build_network, evaluate_predictions
from .storage import DatasetError, GraspData, load_data, split_indices


def make_batch(data: GraspData, indices, rng: np.random.Generator | None):
    """Network inputs and (quality, cos, sin) targets; augmented when rng is given."""
    xs, qs, cs, ss = [], [], [], []
    for i in indices:
        x, rects = normalise_depth(data.depth[i]), data.rects[i]
        if rng is not None:
            x, rects = augment(x, rects, rng)
        q, c, s = draw_maps(rects, x.shape)
        xs.append(x), qs.append(q), cs.append(c), ss.append(s)
    as_t = lambda a: torch.from_numpy(np.stack(a)[:, None])
    return as_t(xs), (as_t(qs), as_t(cs), as_t(ss))


def summed_mse(outputs, targets) -> torch.Tensor:
    """Eq. 3.7: MSE_Q + MSE_cos2θ + MSE_sin2θ, each averaged over images and pixels."""
    return sum(torch.nn.functional.mse_loss(o, t) for o, t in zip(outputs[:3], targets))


def evaluate_split(model, data: GraspData, indices, batch: int = 16) -> tuple[float, float]:
    """(mean loss, grasp accuracy) on un-augmented images."""
    model.eval()
    losses, hits = [], 0
    with torch.no_grad():
        for k in range(0, len(indices), batch):
            chunk = indices[k:k + batch]
            x, targets = make_batch(data, chunk, None)
            out = model(x.contiguous(memory_format=torch.channels_last))
            losses.append(float(summed_mse(out, targets)) * len(chunk))
            hits += sum(evaluate_predictions(out, [data.rects[i] for i in chunk]))
    model.train()
    return sum(losses) / len(indices), hits / len(indices)


def plot_curves(history: list[dict], path: Path, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    epochs = [h["epoch"] for h in history]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    a1.plot(epochs, [h["train_loss"] for h in history], "o-", label="train")
    a1.plot(epochs, [h["val_loss"] for h in history], "o-", label="validation")
    a1.set_xlabel("epoch"), a1.set_ylabel("summed MSE (eq. 3.7)"), a1.legend(), a1.grid(alpha=0.3)
    a2.plot(epochs, [100 * h["val_accuracy"] for h in history], "o-", color="C2")
    a2.set_xlabel("epoch"), a2.set_ylabel("validation grasp accuracy (%)"), a2.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def train_one(network: str, data: GraspData, train_idx, val_idx, args, out: Path) -> dict:
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    model = build_network(network)
    if args.init:
        state = torch.load(args.init, map_location="cpu", weights_only=True)
        if state["network"] != network:
            raise SystemExit(f"--init {args.init} holds a {state['network']} network, not {network}")
        model.load_state_dict(state["state_dict"])
    model = model.to(memory_format=torch.channels_last)
    opt = torch.optim.Adam(model.parameters(), lr=args.lr)
    per_epoch = len(train_idx[: args.images_per_epoch] if args.images_per_epoch else train_idx)
    steps = (args.epochs - args.first_epoch + 1) * -(-per_epoch // args.batch)
    # cosine: lr falls from --lr to ~0 over this run's batches, so the last epochs fine-tune
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=steps) if args.lr_schedule == "cosine" else None
    out.mkdir(parents=True, exist_ok=True)
    history, best, started = [], None, time.monotonic()
    for epoch in range(args.first_epoch, args.epochs + 1):
        order = rng.permutation(train_idx)
        if args.images_per_epoch:
            order = order[: args.images_per_epoch]
        bar = tqdm(range(0, len(order), args.batch), desc=f"{network} epoch {epoch}/{args.epochs}", unit="batch",
                   mininterval=30)
        running = []
        for k in bar:
            x, targets = make_batch(data, order[k:k + args.batch], None if args.no_augment else rng)
            loss = summed_mse(model(x.contiguous(memory_format=torch.channels_last)), targets)
            opt.zero_grad()
            loss.backward()
            opt.step()
            if schedule is not None:
                schedule.step()
            running.append(float(loss))
            bar.set_postfix(loss=f"{np.mean(running[-20:]):.4f}", refresh=False)   # redrawn every mininterval
        val_loss, val_acc = evaluate_split(model, data, val_idx)
        record = {"epoch": epoch, "train_loss": float(np.mean(running)), "val_loss": val_loss,
                  "val_accuracy": val_acc, "lr": opt.param_groups[0]["lr"], "elapsed_s": time.monotonic() - started}
        history.append(record)
        print(json.dumps(record), flush=True)
        state = {"network": network, "state_dict": model.state_dict(), "epoch": epoch, "metrics": record}
        torch.save(state, out / f"epoch_{epoch:02d}.pt")
        if best is None or val_acc > best["val_accuracy"] or (val_acc == best["val_accuracy"] and val_loss < best["val_loss"]):
            best = record
            torch.save(state, out / "best.pt")
        plot_curves(history, out / "curves.png", f"{network}: {len(train_idx)} train / {len(val_idx)} validation images")
        (out / "history.json").write_text(json.dumps({"history": history, "best": best}, indent=1))
    return {"history": history, "best": best}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description="train a grasp network (eq. 3.7, Adam)")
    ap.add_argument("--network", choices=sorted(NETWORKS), default="ours")
    ap.add_argument("--data", type=Path, default=Path("data/grasp_logs"),
                    help="a generated log dataset folder, or a Cornell folder with --cornell")
    ap.add_argument("--cornell", action="store_true", help="--data is a Cornell grasping dataset folder")
    ap.add_argument("--out", type=Path, default=Path("runs/ours"))
    ap.add_argument("--epochs", type=int, default=6)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--lr-schedule", choices=("constant", "cosine"), default="constant",
                    help="constant Adam lr, or cosine decay to ~0 over the run")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--test-fraction", type=float, default=0.1)
    ap.add_argument("--folds", type=int, default=0, help="K-fold cross-validation instead of one 90/10 split")
    ap.add_argument("--images-per-epoch", type=int, default=0, help="cap the images seen per epoch (0: all)")
    ap.add_argument("--no-augment", action="store_true")
    ap.add_argument("--init", type=Path, help="start from this checkpoint's weights (continue a run)")
    ap.add_argument("--first-epoch", type=int, default=1, help="number of the first epoch (when continuing)")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    try:
        data = load_data(args.data, cornell=args.cornell)
    except (DatasetError, FileNotFoundError) as exc:
        raise SystemExit(f"train: refusing {args.data}: {exc}") from None
    n = len(data)
    if args.folds:
        results = []
        for fold in range(args.folds):
            train_idx, val_idx = split_indices(n, args.seed, fold=fold, folds=args.folds)
            results.append(train_one(args.network, data, train_idx, val_idx, args, args.out / f"fold_{fold}"))
        accs = [r["best"]["val_accuracy"] for r in results]
        summary = {"folds": args.folds, "accuracy_mean": float(np.mean(accs)), "accuracy_std": float(np.std(accs)),
                   "per_fold": accs}
        (args.out / "kfold.json").write_text(json.dumps(summary, indent=1))
        print(json.dumps(summary))
    else:
        train_idx, val_idx = split_indices(n, args.seed, test_fraction=args.test_fraction)
        result = train_one(args.network, data, train_idx, val_idx, args, args.out)
        print(json.dumps({"best": result["best"]}))


if __name__ == "__main__":
    main()
