"""Evaluate trained grasp networks on the held-out split: a Table 2.2-style comparison.

    PYTHONPATH=. .venv/bin/python -m models.grasp.evaluate --data data/grasp_logs \
        --weights ours=models/grasp/weights/ours.pt ggcnn=runs/ggcnn/best.pt ggcnn2=runs/ggcnn2/best.pt \
        --out models/grasp/results

A grasp counts when the post-processed best grasp has IoU > 25 % with a ground-truth rectangle
and its angle is within 30 degrees of it (modulo pi). Writes table.md, table.json and
accuracy_by_scene.png to --out.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from .dataset import SCENE_KINDS, normalise_depth
from .inference import evaluate_predictions, load_network
from .storage import load_data, split_indices
from .summary import count_macs, parameter_count

THESIS_TABLE_2_2 = {"ggcnn": 64.6, "ggcnn2": 73.4, "ours": 83.8}   # Cornell, augmented train and test, 10-fold


def accuracy(model, data, indices, batch: int = 16) -> np.ndarray:
    hits = []
    with torch.no_grad():
        for k in tqdm(range(0, len(indices), batch), desc="evaluate", unit="batch", leave=False):
            chunk = indices[k:k + batch]
            x = torch.from_numpy(np.stack([normalise_depth(data.depth[i]) for i in chunk])[:, None])
            hits += evaluate_predictions(model(x), [data.rects[i] for i in chunk])
    return np.array(hits, dtype=bool)


def plot_by_scene(rows: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    kinds = list(rows[0]["by_scene"])
    fig, ax = plt.subplots(figsize=(9, 4))
    width = 0.8 / len(rows)
    for k, row in enumerate(rows):
        ax.bar(np.arange(len(kinds)) + k * width, [100 * row["by_scene"][s] for s in kinds], width,
               label=f"{row['network']} ({100 * row['accuracy']:.1f} %)")
    ax.set_xticks(np.arange(len(kinds)) + width * (len(rows) - 1) / 2, kinds)
    ax.set_ylabel("grasp accuracy on the test split (%)")
    ax.axhline(90, color="k", lw=0.8, ls="--")
    ax.set_ylim(0, 100)
    ax.legend(loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description="Table 2.2-style comparison on the held-out split")
    ap.add_argument("--data", type=Path, default=Path("data/grasp_logs"))
    ap.add_argument("--weights", nargs="+", required=True, metavar="NAME=CHECKPOINT")
    ap.add_argument("--out", type=Path, default=Path("models/grasp/results"))
    ap.add_argument("--seed", type=int, default=0, help="the split seed used for training")
    ap.add_argument("--test-fraction", type=float, default=0.1)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    data = load_data(args.data)
    _, test_idx = split_indices(len(data), args.seed, test_fraction=args.test_fraction)
    meta = np.load(args.data / "meta.npz")
    kinds = meta["kinds"][test_idx]
    rows = []
    for item in args.weights:
        label, _, path = item.partition("=")
        model = load_network(path)
        state = torch.load(path, map_location="cpu", weights_only=True)
        hits = accuracy(model, data, test_idx)
        rows.append({
            "network": label, "checkpoint": str(path), "epoch": int(state["epoch"]),
            "accuracy": float(hits.mean()), "correct": int(hits.sum()), "test_images": int(len(hits)),
            "by_scene": {k: float(hits[kinds == i].mean()) for i, k in enumerate(SCENE_KINDS) if (kinds == i).any()},
            "parameters": parameter_count(model),
            "multiply_adds_G": sum(count_macs(model).values()) / 1e9,
            "training_elapsed_s": float(state["metrics"].get("elapsed_s", float("nan"))),
            "thesis_table_2_2_percent": THESIS_TABLE_2_2.get(label),
        })
        print(json.dumps(rows[-1]))
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "table.json").write_text(json.dumps({"test_images": int(len(test_idx)), "data": str(args.data),
                                                     "split_seed": args.seed, "rows": rows}, indent=1))
    lines = ["| Network | Epochs | Test accuracy (synthetic logs) | Thesis Table 2.2 (Cornell, aug/aug) | Parameters | G multiply-adds |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        thesis = f"{r['thesis_table_2_2_percent']:.1f} %" if r["thesis_table_2_2_percent"] else "-"
        lines.append(f"| {r['network']} | {r['epoch']} | {100 * r['accuracy']:.1f} % ({r['correct']}/{r['test_images']}) "
                     f"| {thesis} | {r['parameters']:,} | {r['multiply_adds_G']:.3f} |")
    lines += ["", "By scene kind (test split):", "",
              "| Network | " + " | ".join(rows[0]["by_scene"]) + " |", "|---|" + "---|" * len(rows[0]["by_scene"])]
    for r in rows:
        lines.append(f"| {r['network']} | " + " | ".join(f"{100 * v:.1f} %" for v in r["by_scene"].values()) + " |")
    (args.out / "table.md").write_text("\n".join(lines) + "\n")
    plot_by_scene(rows, args.out / "accuracy_by_scene.png")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
