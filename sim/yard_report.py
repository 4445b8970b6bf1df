"""The yard benchmark's report (issue 12): totals, floors and summary files from one record per
yard, as `python -m sim.eval_yard` collects them.

    print_progress(i, n, record)                            # one line as each yard finishes
    totals = write_summary(records, out_dir, meta)          # summary.json, summary.md, summary.png

A record has: seed, logs_in_scene, reachable_logs_truth, logs_in_bunk_truth,
reachable_in_bunk_truth, inventory_count, grasps_attempted, grasps_succeeded, logs_per_grasp,
cycles, mean_cycle_time_sim_s, sim_time_s, wall_time_s, logs_per_sim_hour, finish_reason,
area_clear_with_reachable_left, max_attempts_per_target, failures ({kind: count} for every kind
of FAILURE_KINDS) and left ([{x, y, distance_m, reason}], every log left in the yard).
meta has: first_seed, yards, chaos, command, started (ISO time).
"""
from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

from sim.cycle_phases import PHASES, SWING_AT, phase_statistics, swing_statistics

FAILURE_KINDS = ("never_seen", "grasp_missed", "dropped_in_carry", "unreachable",
                 "unload_refused", "bunk_full", "timeout")
SUMMED = ("logs_in_scene", "reachable_logs_truth", "logs_in_bunk_truth",
          "reachable_in_bunk_truth", "inventory_count", "grasps_attempted", "grasps_succeeded",
          "cycles", "sim_time_s", "wall_time_s")
# The floors of issue 12; with --chaos the overall share drops to 90 %.
OVERALL_FLOOR_PCT, CHAOS_OVERALL_FLOOR_PCT = 95.0, 90.0
WORST_YARD_FLOOR_PCT = 85.0
INVENTORY_EXACT_FLOOR_PCT = 90.0          # 18 of 20 yards
INVENTORY_ERROR_FLOOR_PCT = 2.0           # of the logs in the bunk
MAX_ATTEMPTS_PER_TARGET = 2
WALL_PER_YARD_FLOOR_S = 180.0             # 20 yards in 60 min
FAILURE_COLOURS = {"never_seen": "tab:purple", "grasp_missed": "tab:orange",
                   "dropped_in_carry": "tab:red", "unreachable": "tab:brown",
                   "unload_refused": "tab:pink", "bunk_full": "tab:olive", "timeout": "tab:cyan"}
UNEXPLAINED_COLOUR = "tab:gray"


def yard_share(record: dict) -> float | None:
    """Share of the yard's reachable logs that ended in the bunk; None without reachable logs."""
    reachable = record["reachable_logs_truth"]
    return record["reachable_in_bunk_truth"] / reachable if reachable else None


def inventory_error(record: dict) -> int:
    return abs(record["inventory_count"] - record["logs_in_bunk_truth"])


def weighted_mean(records: list[dict], key: str, weight: str) -> float | None:
    """Mean of a per-yard rate over all yards, each yard weighted by what the rate is over."""
    pairs = [(r[key], r[weight]) for r in records if r[key] is not None and r[weight]]
    total = sum(w for _, w in pairs)
    return sum(v * w for v, w in pairs) / total if total else None


def totals_of(records: list[dict], chaos: bool = False) -> dict:
    """Sums, shares, the inventory's error, failures by kind, and the floors with pass/fail."""
    totals = {"yards": len(records), **{key: sum(r[key] for r in records) for key in SUMMED}}
    shares = {r["seed"]: yard_share(r) for r in records if yard_share(r) is not None}
    worst_seed = min(shares, key=shares.get) if shares else None
    loaded, error = totals["logs_in_bunk_truth"], sum(map(inventory_error, records))
    exact = sum(inventory_error(r) == 0 for r in records)
    totals.update({
        "reachable_in_bunk_pct": _pct(totals["reachable_in_bunk_truth"],
                                      totals["reachable_logs_truth"]),
        "worst_yard_pct": _pct(shares[worst_seed], 1) if shares else None,
        "worst_yard_seed": worst_seed,
        "inventory_exact_yards": exact,
        "inventory_error_logs": error,
        "inventory_error_pct": _pct(error, loaded),
        "logs_per_grasp": weighted_mean(records, "logs_per_grasp", "grasps_succeeded"),
        "mean_cycle_time_sim_s": weighted_mean(records, "mean_cycle_time_sim_s", "cycles"),
        "logs_per_sim_hour": weighted_mean(records, "logs_per_sim_hour", "sim_time_s"),
        "mean_wall_per_yard_s": totals["wall_time_s"] / len(records) if records else None,
        "failures": {kind: sum(r["failures"][kind] for r in records) for kind in FAILURE_KINDS},
        "finish_reasons": dict(Counter(r["finish_reason"] for r in records)),
        "m3_in_bunk_truth": round(sum(r.get("m3_in_bunk_truth", 0.0) for r in records), 3),
        "phases": phase_statistics([row for r in records for row in r.get("cycle_phases", [])]),
        "swing": swing_statistics({where: [a for r in records for a in r.get("swing_rad", {}).get(where, [])]
                                   for where in SWING_AT.values()}),
        "losses": losses_by_phase(records),
    })
    totals["m3_per_sim_hour"] = (round(3600.0 * totals["m3_in_bunk_truth"] / totals["sim_time_s"], 2)
                                 if totals["sim_time_s"] else None)
    totals["floors"] = floors_of(records, totals, chaos)
    totals["all_floors_pass"] = all(f["pass"] for f in totals["floors"].values())
    return totals


def losses_by_phase(records: list[dict]) -> dict[str, dict[str, int]]:
    """Where loads were lost (plant truth, sim.cycle_phases.load_losses and
    sim.eval_yard.bunk_losses): logs out of the shut tongs, and logs that left the bunk, by the
    motion action/phase running then."""
    held = Counter(f"{x['action']}/{x['phase']}" for r in records for x in r.get("load_losses", [])
                   for _ in range(x["held_before"] - x["held_after"]))
    bunk = Counter(f"{x['action']}/{x['phase']}" for r in records for x in r.get("bunk_losses", []))
    return {"out_of_the_tongs": dict(held.most_common()), "off_the_bunk": dict(bunk.most_common())}


def floors_of(records: list[dict], totals: dict, chaos: bool) -> dict:
    """{name: {required, value, pass}} for each floor of issue 12."""
    overall = CHAOS_OVERALL_FLOOR_PCT if chaos else OVERALL_FLOOR_PCT
    exact_pct = _pct(totals["inventory_exact_yards"], len(records))
    clear_left = sum(bool(r["area_clear_with_reachable_left"]) for r in records)
    attempts = max((r["max_attempts_per_target"] for r in records), default=0)
    error_pct = totals["inventory_error_pct"]
    return {
        "reachable_in_bunk_overall": {
            "required": f">= {overall:g} % of reachable logs in the bunk",
            "value": totals["reachable_in_bunk_pct"],
            "pass": _at_least(totals["reachable_in_bunk_pct"], overall)},
        "reachable_in_bunk_worst_yard": {
            "required": f"no yard below {WORST_YARD_FLOOR_PCT:g} %",
            "value": totals["worst_yard_pct"],
            "pass": _at_least(totals["worst_yard_pct"], WORST_YARD_FLOOR_PCT)},
        "area_clear_with_reachable_left": {
            "required": "no yard ends 'area clear' with a reachable log left",
            "value": clear_left, "pass": clear_left == 0},
        "inventory_exact": {
            "required": f"inventory = bunk truth in >= {INVENTORY_EXACT_FLOOR_PCT:g} % of yards",
            "value": exact_pct, "pass": _at_least(exact_pct, INVENTORY_EXACT_FLOOR_PCT)},
        "inventory_error": {
            "required": f"total |inventory - truth| <= {INVENTORY_ERROR_FLOOR_PCT:g} % of the "
                        "logs in the bunk",
            "value": error_pct,
            # Nothing loaded: only an inventory of nothing is right.
            "pass": _at_most(error_pct, INVENTORY_ERROR_FLOOR_PCT) if error_pct is not None
            else totals["inventory_error_logs"] == 0},
        "attempts_per_target": {
            "required": f"no target attempted more than {MAX_ATTEMPTS_PER_TARGET} times",
            "value": attempts, "pass": attempts <= MAX_ATTEMPTS_PER_TARGET},
        "wall_time": {
            "required": f"mean wall time per yard <= {WALL_PER_YARD_FLOOR_S:g} s "
                        "(20 yards in 60 min)",
            "value": totals["mean_wall_per_yard_s"],
            "pass": _at_most(totals["mean_wall_per_yard_s"], WALL_PER_YARD_FLOOR_S)},
    }


def write_summary(records: list[dict], out_dir: Path, meta: dict) -> dict:
    """Write out_dir/summary.json, summary.md and summary.png; returns the totals."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    totals = totals_of(records, meta["chaos"])
    (out_dir / "summary.json").write_text(json.dumps(
        {"meta": meta, "totals": totals, "yards": records}, indent=1))
    (out_dir / "summary.md").write_text(summary_markdown(records, totals, meta))
    plot_summary(records, totals, meta, out_dir / "summary.png")
    plot_phases(records, out_dir / "phases.png")
    return totals


def print_progress(i: int, n: int, record: dict) -> None:
    """One line for a finished yard; i counts the yards done, this one included (1..n)."""
    share = yard_share(record)
    failed = ", ".join(f"{k} {v}" for k, v in record["failures"].items() if v) or "no failures"
    print(f"yard {i}/{n} seed {record['seed']}: {record['reachable_in_bunk_truth']}/"
          f"{record['reachable_logs_truth']} reachable logs in the bunk ({_fmt(_pct(share, 1))} %),"
          f" inventory {record['inventory_count']} (truth {record['logs_in_bunk_truth']}), "
          f"grasps {record['grasps_succeeded']}/{record['grasps_attempted']}, {failed}, "
          f"{record['wall_time_s']:.0f} s wall: {record['finish_reason']}", flush=True)


def summary_markdown(records: list[dict], totals: dict, meta: dict) -> str:
    lines = [
        "# Yard benchmark (issue 12)", "",
        f"`{meta['command']}`, started {meta['started']}: {meta['yards']} yards from seed "
        f"{meta['first_seed']}, chaos {'on' if meta['chaos'] else 'off'}.", "",
        "| seed | logs | reachable | in bunk | reachable in bunk | share % | inventory | grasps "
        "ok/tried | logs/grasp | cycles | cycle s (sim) | logs/sim h | wall s | failures | "
        "finish |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in records:
        failed = ", ".join(f"{k} {v}" for k, v in r["failures"].items() if v) or "-"
        lines.append(
            f"| {r['seed']} | {r['logs_in_scene']} | {r['reachable_logs_truth']} | "
            f"{r['logs_in_bunk_truth']} | {r['reachable_in_bunk_truth']} | "
            f"{_fmt(_pct(yard_share(r), 1))} | {r['inventory_count']} | "
            f"{r['grasps_succeeded']}/{r['grasps_attempted']} | {_fmt(r['logs_per_grasp'], 2)} | "
            f"{r['cycles']} | {_fmt(r['mean_cycle_time_sim_s'])} | "
            f"{_fmt(r['logs_per_sim_hour'], 0)} | {r['wall_time_s']:.0f} | {failed} | "
            f"{r['finish_reason']} |")
    t = totals
    lines += [
        "", "## Totals", "",
        f"- Reachable logs in the bunk: {t['reachable_in_bunk_truth']} of "
        f"{t['reachable_logs_truth']} ({_fmt(t['reachable_in_bunk_pct'])} %); worst yard: seed "
        f"{t['worst_yard_seed']}, {_fmt(t['worst_yard_pct'])} %. Logs in the scenes: "
        f"{t['logs_in_scene']}, in the bunk (truth): {t['logs_in_bunk_truth']}.",
        f"- Inventory: {t['inventory_count']} counted; equal to the bunk's truth in "
        f"{t['inventory_exact_yards']} of {t['yards']} yards; total |inventory - truth| "
        f"{t['inventory_error_logs']} ({_fmt(t['inventory_error_pct'])} % of the logs in the "
        f"bunk).",
        f"- Grasps: {t['grasps_succeeded']} of {t['grasps_attempted']} succeeded, "
        f"{_fmt(t['logs_per_grasp'], 2)} logs per grasp; {t['cycles']} cycles, mean cycle "
        f"{_fmt(t['mean_cycle_time_sim_s'])} s (sim); {_fmt(t['logs_per_sim_hour'], 0)} logs per "
        f"simulated hour.",
        f"- Time: {t['wall_time_s']:.0f} s wall ({_fmt(t['mean_wall_per_yard_s'], 0)} s per yard), "
        f"{t['sim_time_s']:.0f} s simulated.",
        f"- Volume in the bunk (truth, logs as cylinders): {_fmt(t['m3_in_bunk_truth'], 2)} m3, "
        f"{_fmt(t['m3_per_sim_hour'], 2)} m3 per simulated hour.",
        "- Failures: " + ", ".join(f"{k} {v}" for k, v in t["failures"].items()) + ".",
        "- Finish: " + ", ".join(f"{k} ({v})" for k, v in t["finish_reasons"].items()) + ".",
        "", "## Floors", "", "| floor | measured | |", "|---|---|---|",
    ]
    lines += [f"| {f['required'].replace('|', '&#124;')} | {_fmt(f['value'])} | "
              f"{'pass' if f['pass'] else '**FAIL**'} |" for f in t["floors"].values()]
    lines += ["", "## Where a cycle's time goes (simulated s, cycles that reached a grasp)", "",
              "| phase | " + " | ".join(PHASES) + " | total |", "|---" * (len(PHASES) + 2) + "|"]
    for stat in ("mean", "median"):
        lines.append(f"| {stat} | " + " | ".join(_fmt(t["phases"][p][stat]) for p in (*PHASES, "total")) + " |")
    lines += ["", "![phases per cycle](phases.png)", "",
              "Grapple swing (plant truth: the grapple's tilt from plumb, largest over the second "
              "before): " + "; ".join(f"{where} median {_fmt(v.get('median_deg'), 2)} deg, max "
                                      f"{_fmt(v.get('max_deg'), 2)} deg (n = {v['n']})"
                                      for where, v in t["swing"].items()) + "."]
    losses = t["losses"]
    lines += ["", "## Where loads were lost (plant truth)", "",
              "Out of the shut tongs after the lift began, by motion phase: "
              + (", ".join(f"{k} {v}" for k, v in losses["out_of_the_tongs"].items()) or "none")
              + ". Off the bunk (a log that lay in it and left it), by the phase running then: "
              + (", ".join(f"{k} {v}" for k, v in losses["off_the_bunk"].items()) or "none")
              + ". (A held log set down on the load while the tongs still lower counts under "
                "unload/lower though it stays in the bunk: the tongs no longer touch it.)"]
    lines += ["", "## Logs left in the yard", ""]
    lines += [f"- seed {r['seed']}: " + "; ".join(
        f"({log['x']:.2f}, {log['y']:.2f}) {log['distance_m']:.1f} m: {log['reason']}"
        for log in r["left"]) for r in records if r["left"]] or ["None."]
    return "\n".join(lines + ["", "![reachable logs per yard](summary.png)", ""])


def plot_phases(records: list[dict], path: Path) -> None:
    """A stacked bar per yard: the median cycle's phases (simulated s)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(max(8.0, 0.45 * len(records) + 3), 5.0))
    bottom = [0.0] * len(records)
    colours = plt.get_cmap("tab20").colors
    for i, phase in enumerate(PHASES):
        values = [phase_statistics(r.get("cycle_phases", []))[phase]["median"] or 0.0 for r in records]
        ax.bar(range(len(records)), values, bottom=bottom, color=colours[i % len(colours)], label=phase)
        bottom = [b + v for b, v in zip(bottom, values)]
    ax.set_xticks(range(len(records)), [str(r["seed"]) for r in records], rotation=45)
    ax.set(xlabel="yard seed", ylabel="median cycle, simulated s", title="Where a loading cycle's time goes")
    ax.legend(ncol=4, fontsize=8, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def reachable_left_by_kind(record: dict) -> dict[str, float]:
    """The yard's reachable logs left outside the bunk, shared among the failure kinds in
    proportion to its failure counts ('unexplained' when it counted no failure)."""
    left = record["reachable_logs_truth"] - record["reachable_in_bunk_truth"]
    counts = {kind: record["failures"][kind] for kind in FAILURE_KINDS}
    failures = sum(counts.values())
    if not failures:
        return {"unexplained": float(left)}
    return {kind: left * count / failures for kind, count in counts.items()}


def plot_summary(records: list[dict], totals: dict, meta: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = range(len(records))
    fig, ax = plt.subplots(figsize=(max(8.0, 0.45 * len(records) + 3), 5.5))
    bottom = [float(r["reachable_in_bunk_truth"]) for r in records]
    ax.bar(x, bottom, color="tab:green", label="reachable, in the bunk")
    split = [reachable_left_by_kind(r) for r in records]
    colours = {**FAILURE_COLOURS, "unexplained": UNEXPLAINED_COLOUR}
    for kind, colour in colours.items():
        heights = [s.get(kind, 0.0) for s in split]
        if any(heights):
            ax.bar(x, heights, bottom=bottom, color=colour,
                   label=f"reachable, left: {kind.replace('_', ' ')}")
            bottom = [b + h for b, h in zip(bottom, heights)]
    ax.set_xticks(list(x), [str(r["seed"]) for r in records], rotation=45)
    ax.set_xlabel("yard seed")
    ax.set_ylabel("reachable logs")
    ax.set_title(f"Yard benchmark, {meta['yards']} yards from seed {meta['first_seed']}"
                 f"{' with chaos' if meta['chaos'] else ''}:\n"
                 f"{_fmt(totals['reachable_in_bunk_pct'])} % of reachable logs in the bunk")
    # Below the axes, so that no bar hides under it.
    ax.legend(fontsize=8, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.22))
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _pct(part: float | None, whole: float) -> float | None:
    return None if part is None or not whole else 100.0 * part / whole


def _at_least(value: float | None, floor: float) -> bool:
    return value is not None and value >= floor


def _at_most(value: float | None, floor: float) -> bool:
    return value is not None and value <= floor


def _fmt(value: float | int | None, digits: int = 1) -> str:
    if value is None:
        return "-"
    return str(value) if isinstance(value, int) else f"{value:.{digits}f}"
