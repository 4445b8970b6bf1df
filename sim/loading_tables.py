"""The chapter 4 grasping evaluations written up: Markdown tables beside the thesis' and plots
(sim/eval_loading.py runs them)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

# Thesis Table 4.4 (simulation) and 4.5 (real crane): successes, optimal, sub-optimal labels.
THESIS_44 = {1: (5, 5, ""), 2: (5, 3, "SE, NI"), 3: (5, 4, "NI"), 4: (5, 5, ""), 5: (4, 3, "SE"),
             6: (5, 4, "NI"), 7: (5, 3, "SE, SE"), 8: (5, 5, ""), 9: (5, 4, "NI"),
             10: (5, 2, "SE, SE, SE"), 11: (5, 5, ""), 12: (5, 5, "")}
THESIS_45 = {1: (5, 5, ""), 2: (5, 5, ""), 3: (5, 4, "NI"), 4: (5, 3, "NI, NI"), 5: (5, 3, "MA, SE"),
             6: (5, 5, ""), 7: (5, 5, ""), 8: (5, 5, ""), 9: (5, 4, "NI"), 10: (4, 4, ""),
             11: (4, 4, ""), 12: (5, 4, "MA")}
THESIS_411 = {"unaligned": {"O": 35, "NI": 22, "F": 3}, "aligned": {"O": 57, "NI": 3, "F": 0}}


def table44_markdown(result: dict) -> str:
    attempts = result["attempts"]
    rows = []
    lines = ["## Table 4.4 protocol in simulation: ours beside the thesis", "",
             "| Log config. | " + " | ".join(str(c) for c in range(1, 13)) + " | total |",
             "|---|" + "---|" * 13]
    per = {c: [a for a in attempts if a["config"] == c] for c in range(1, 13)}
    succ = [sum(a["success"] for a in per[c]) for c in range(1, 13)]
    opt = [sum(a["category"] == "O" for a in per[c]) for c in range(1, 13)]
    sub = [", ".join(a["category"] for a in per[c] if a["success"] and a["category"] != "O") or "n/a"
           for c in range(1, 13)]
    n = [len(per[c]) for c in range(1, 13)]
    rows.append("| Grasp success (ours) | " + " | ".join(f"{s}/{k}" if k else "-" for s, k in zip(succ, n))
                + f" | **{sum(succ)}/{sum(n)}** |")
    rows.append("| ↳ Optimal (ours) | " + " | ".join(str(o) for o in opt) + f" | **{sum(opt)}** |")
    rows.append("| ↳ Sub-optimal (ours) | " + " | ".join(sub) + " | |")
    for label, table in (("thesis sim. (4.4)", THESIS_44), ("thesis crane (4.5)", THESIS_45)):
        rows.append(f"| Grasp success, {label} | " + " | ".join(str(table[c][0]) for c in range(1, 13))
                    + f" | {sum(t[0] for t in table.values())} |")
        rows.append(f"| ↳ Optimal, {label} | " + " | ".join(str(table[c][1]) for c in range(1, 13))
                    + f" | {sum(t[1] for t in table.values())} |")
        rows.append(f"| ↳ Sub-optimal, {label} | " + " | ".join(table[c][2] or "n/a" for c in range(1, 13)) + " | |")
    cats = {k: sum(a["category"] == k for a in attempts if a["success"]) for k in ("NI", "SE", "MA")}
    failures = [f"- config {a['config']} attempt {a['attempt']}: {'; '.join(a.get('reasons', []))}"
                for a in attempts if not a["success"]]
    return "\n".join(lines + rows + [
        "", f"Sub-optimal: NI {cats['NI']}, SE {cats['SE']}, MA {cats['MA']}. "
            f"Wall time {result['wall_s']:.0f} s for {len(attempts)} attempts "
            f"(floors: >= 58/60 successes, >= 51/60 optimal, <= 900 s). Grasp network: "
            f"{result.get('grasp_weights', '?')}; plant at --speed {result.get('plant_speed', '?')}.",
        "", "Failures:" if failures else "No failures.", *failures, ""])


def table44_plot(result: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    attempts = result["attempts"]
    configs = np.arange(1, 13)
    ours_s = [sum(a["success"] for a in attempts if a["config"] == c) for c in configs]
    ours_o = [sum(a["category"] == "O" for a in attempts if a["config"] == c) for c in configs]
    fig, ax = plt.subplots(figsize=(10, 4))
    w = 0.2
    ax.bar(configs - 1.5 * w, ours_s, w, label="success (ours)", color="tab:green")
    ax.bar(configs - 0.5 * w, ours_o, w, label="optimal (ours)", color="tab:olive")
    ax.bar(configs + 0.5 * w, [THESIS_44[c][0] for c in configs], w, label="success (thesis 4.4)", color="tab:blue")
    ax.bar(configs + 1.5 * w, [THESIS_44[c][1] for c in configs], w, label="optimal (thesis 4.4)", color="tab:cyan")
    ax.set_xticks(configs)
    ax.set_xlabel("Table 4.3 log configuration")
    ax.set_ylabel("attempts of 5")
    ax.set_ylim(0, 5.8)
    ax.legend(ncol=4, fontsize=8, loc="upper center")
    ax.set_title("Grasp outcomes per configuration: ours vs thesis Table 4.4")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def table411_markdown(result: dict) -> str:
    u, a = result["cases"]["unaligned"]["counts"], result["cases"]["aligned"]["counts"]
    tu, ta = THESIS_411["unaligned"], THESIS_411["aligned"]
    n = sum(u.values())
    lines = ["## Table 4.11 protocol: grasp plans on single logs by virtual camera orientation", "",
             "| | θ_camera = 0 (ours) | θ_log − θ_camera = 0.79 rad (ours) | θ_camera = 0 (thesis) | 0.79 rad (thesis) |",
             "|---|---|---|---|---|"]
    for k, label in (("O", "Optimal"), ("NI", "Non Intuitive"), ("F", "Failure")):
        lines.append(f"| {label} | {u[k]} | {a[k]} | {tu[k]} | {ta[k]} |")
    lines += ["", f"{n} logs per case; floor: >= 57/60 optimal aligned. Wall time {result['wall_s']:.0f} s. "
              f"Grasp network: {result.get('grasp_weights', '?')}.", ""]
    return "\n".join(lines)


def table411_plot(result: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4))
    classes = ["O", "NI", "F"]
    x = np.arange(len(classes))
    w = 0.2
    for k, (label, counts, colour) in enumerate((
            ("yaw 0 (ours)", result["cases"]["unaligned"]["counts"], "tab:orange"),
            ("aligned 0.79 (ours)", result["cases"]["aligned"]["counts"], "tab:green"),
            ("yaw 0 (thesis)", THESIS_411["unaligned"], "navajowhite"),
            ("aligned 0.79 (thesis)", THESIS_411["aligned"], "lightgreen"))):
        ax.bar(x + (k - 1.5) * w, [counts[c] for c in classes], w, label=label, color=colour)
    ax.set_xticks(x, ["Optimal", "Non intuitive", "Failure"])
    ax.set_ylabel("grasp plans of 60")
    ax.legend(fontsize=8)
    ax.set_title("Table 4.11: virtual camera orientation and grasp plans")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
