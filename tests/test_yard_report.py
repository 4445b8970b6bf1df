"""The yard benchmark's report (issue 12) from synthetic per-yard records: files, totals, floors."""
import json

import pytest

from sim.yard_report import (FAILURE_KINDS, print_progress, reachable_left_by_kind, totals_of,
                             write_summary)

META = {"first_seed": 100, "yards": 3, "chaos": False, "command": "python -m sim.eval_yard",
        "started": "2026-12-15T04:00:00+00:00"}


def record(seed: int, reachable: int = 10, in_bunk: int = 10, inventory: int | None = None,
           failures: dict | None = None, **fields) -> dict:
    """A yard where `in_bunk` of `reachable` reachable logs (plus one out of reach) were loaded."""
    base = {
        "seed": seed, "logs_in_scene": reachable + 1, "reachable_logs_truth": reachable,
        "logs_in_bunk_truth": in_bunk, "reachable_in_bunk_truth": in_bunk,
        "inventory_count": in_bunk if inventory is None else inventory,
        "grasps_attempted": 6, "grasps_succeeded": 5, "logs_per_grasp": in_bunk / 5,
        "cycles": 5, "mean_cycle_time_sim_s": 40.0, "sim_time_s": 200.0, "wall_time_s": 120.0,
        "logs_per_sim_hour": in_bunk / 200.0 * 3600, "finish_reason": "area clear",
        "area_clear_with_reachable_left": False, "max_attempts_per_target": 1,
        "failures": {kind: 0 for kind in FAILURE_KINDS} | (failures or {}),
        "left": [{"x": 7.4, "y": 1.0, "distance_m": 7.5, "reason": "beyond reach"}],
    }
    return base | fields


def test_summary_files_are_written(tmp_path):
    records = [record(100), record(101, in_bunk=9, failures={"grasp_missed": 2}), record(102)]
    totals = write_summary(records, tmp_path / "yard", META)
    doc = json.loads((tmp_path / "yard" / "summary.json").read_text())
    assert doc["meta"] == META and doc["totals"] == totals and doc["yards"] == records
    md = (tmp_path / "yard" / "summary.md").read_text()
    assert "python -m sim.eval_yard" in md and "## Floors" in md and "## Logs left" in md
    assert sum(line.startswith("| 10") for line in md.splitlines()) == 3    # one row per yard
    assert "7.5 m: beyond reach" in md
    png = (tmp_path / "yard" / "summary.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and png[12:16] == b"IHDR"
    width, height = int.from_bytes(png[16:20], "big"), int.from_bytes(png[20:24], "big")
    assert width > 300 and height > 200


def test_totals_sum_the_yards_and_take_the_worst():
    records = [record(100, reachable=10, in_bunk=10),
               record(101, reachable=8, in_bunk=6, inventory=7,
                      failures={"grasp_missed": 3, "never_seen": 1}),
               record(102, reachable=12, in_bunk=11, inventory=9,
                      failures={"unreachable": 1, "grasp_missed": 1})]
    t = totals_of(records)
    assert t["yards"] == 3 and t["logs_in_scene"] == 33 and t["reachable_logs_truth"] == 30
    assert t["reachable_in_bunk_truth"] == 27 and t["logs_in_bunk_truth"] == 27
    assert t["reachable_in_bunk_pct"] == pytest.approx(90.0)
    assert t["worst_yard_seed"] == 101 and t["worst_yard_pct"] == pytest.approx(75.0)
    assert t["inventory_count"] == 26 and t["inventory_exact_yards"] == 1
    assert t["inventory_error_logs"] == 3 and t["inventory_error_pct"] == pytest.approx(100 / 9)
    assert t["failures"] == {**{k: 0 for k in FAILURE_KINDS}, "grasp_missed": 4,
                             "never_seen": 1, "unreachable": 1}
    assert t["wall_time_s"] == 360.0 and t["mean_wall_per_yard_s"] == 120.0
    assert t["grasps_succeeded"] == 15 and t["logs_per_grasp"] == pytest.approx(27 / 15)
    assert t["finish_reasons"] == {"area clear": 3}


def test_floors_pass_on_a_clean_run():
    t = totals_of([record(100 + i) for i in range(20)])
    assert t["all_floors_pass"]
    assert all(f["pass"] for f in t["floors"].values())
    assert t["floors"]["reachable_in_bunk_overall"]["value"] == 100.0


def floors_failed(records, chaos=False) -> set[str]:
    return {name for name, f in totals_of(records, chaos)["floors"].items() if not f["pass"]}


def test_each_floor_fails_where_it_should():
    good = [record(100 + i) for i in range(19)]
    # One yard at 80 %: the overall share stays above 95 %, the worst yard does not.
    assert floors_failed(good + [record(200, in_bunk=8, failures={"grasp_missed": 2})]) == {
        "reachable_in_bunk_worst_yard"}
    assert floors_failed(good + [record(200, in_bunk=9, area_clear_with_reachable_left=True)]) \
        == {"area_clear_with_reachable_left"}
    assert floors_failed(good + [record(200, max_attempts_per_target=3)]) == {
        "attempts_per_target"}
    assert floors_failed(good + [record(200, wall_time_s=1400.0)]) == {"wall_time"}   # 184 s mean
    # Inventory off by one in 3 of 20 yards: 85 % exact, and 3 of 200 logs (1.5 %) wrong.
    assert floors_failed(good[:17] + [record(200 + i, inventory=11) for i in range(3)]) == {
        "inventory_exact"}
    # One yard off by 5: 95 % exact, but 5 of 200 logs (2.5 %) wrong.
    assert floors_failed(good + [record(200, inventory=15)]) == {"inventory_error"}


def test_chaos_lowers_the_overall_floor_to_90_percent():
    records = [record(100 + i, in_bunk=9, failures={"timeout": 1}) for i in range(10)]
    assert "reachable_in_bunk_overall" in floors_failed(records)
    assert "reachable_in_bunk_overall" not in floors_failed(records, chaos=True)


def test_reachable_logs_left_are_shared_by_failure_kind():
    split = reachable_left_by_kind(record(1, reachable=10, in_bunk=6,
                                          failures={"grasp_missed": 2, "never_seen": 2}))
    assert split["grasp_missed"] == 2.0 and split["never_seen"] == 2.0
    assert sum(split.values()) == 4.0
    assert reachable_left_by_kind(record(2, reachable=10, in_bunk=8)) == {"unexplained": 2.0}


def test_progress_is_one_line_per_yard(capsys):
    print_progress(2, 20, record(101, in_bunk=9, failures={"grasp_missed": 2}))
    out = capsys.readouterr().out
    assert out.count("\n") == 1
    assert "yard 2/20 seed 101" in out and "9/10" in out and "grasp_missed 2" in out


def test_losses_are_summed_by_phase():
    r1 = record(1, load_losses=[{"action": "grasp", "phase": "lift", "held_before": 2, "held_after": 1},
                                {"action": "unload", "phase": "transfer", "held_before": 3, "held_after": 1}],
                bunk_losses=[{"action": "release", "phase": "open", "from": [1.8, -3.6, 1.1]}])
    r2 = record(2, bunk_losses=[{"action": "grasp", "phase": "descend", "from": [1.2, -3.0, 1.3]}])
    losses = totals_of([r1, r2, record(3)])["losses"]
    assert losses == {"out_of_the_tongs": {"unload/transfer": 2, "grasp/lift": 1},
                      "off_the_bunk": {"release/open": 1, "grasp/descend": 1}}
