"""The yard benchmark's scoring: where a log was left and why, attempts per target, the verdicts."""
from __future__ import annotations

import os
import signal
import time
from types import SimpleNamespace

import numpy as np
import pytest

from crane import description as desc
from schemas import codec
from sim.eval_yard import (FAILURE_KINDS, aimed_truth, classify_left, grasp_outcomes, max_attempts_per_target, score, verdict,
                           verify_summary)
from sim.deployment import stop_on_sigterm
from sim.scenes.yard import random_yard

T = codec.msgtype


def log(x, y, z=0.15, id=0):
    return T("loader_msgs/msg/Log")(id=id, pose=codec.pose((x, y, z), (0.0, 0.0, 0.0, 1.0)), roll=0.0, pitch=0.0,
                                    yaw=0.0, length=2.6, diameter=0.25, confidence=1.0, visible_fraction=1.0)


def yard_map(logs=(), left=(), reasons=()):
    return T("loader_msgs/msg/YardMap")(header=codec.header(0.0), logs=list(logs), left=list(left),
                                        left_reasons=list(reasons), sector_bearings=np.zeros(0),
                                        sector_seen=np.zeros(0), sector_clear=np.zeros(0, bool), area_clear=False)


def test_a_left_log_is_classified_by_where_it_lies_and_the_map():
    bx, by = desc.BUNK.centre
    m = yard_map(logs=[log(4.0, 1.0)], left=[log(4.0, -1.0), log(5.0, 2.0)],
                 reasons=["missed 2 times", "grasp refused: above-target pose in collision"])
    assert classify_left((bx + 0.5, by - 2.0, 0.15), m, "area clear", False) == "dropped_in_carry"
    # a pile laid behind the bunk and never lifted: its logs were missed there, not dropped
    behind = yard_map(left=[log(bx + 0.4, by - 2.5)], reasons=["missed 2 times"])
    assert classify_left((bx + 0.5, by - 2.5, 0.15), behind, "area clear", False, moved=False) == "grasp_missed"
    assert classify_left((bx + 0.5, by - 2.5, 0.15), behind, "area clear", False, moved=True) == "dropped_in_carry"
    assert classify_left((4.1, -1.0, 0.15), m, "area clear", False) == "grasp_missed"
    assert classify_left((5.0, 2.2, 0.15), m, "area clear", False) == "unreachable"
    assert classify_left((4.0, 1.1, 0.15), m, "bunk full: 30 logs loaded", False) == "bunk_full"
    assert classify_left((4.0, 1.1, 0.15), m, "", True) == "timeout"
    assert classify_left((4.0, 1.1, 0.15), m, "giving up after 6 failed cycles", False) == "grasp_missed"
    assert classify_left((-3.0, 4.0, 0.15), m, "area clear", False) == "never_seen"


def test_attempts_per_target_and_the_verdicts():
    missed = [(4.0, 1.0, False), (4.05, 1.02, False), (5.0, 1.0, True), (4.0, 0.98, False)]
    assert max_attempts_per_target(missed) == 3
    assert max_attempts_per_target([]) == 0
    # a stacked spot: each load taken there ends a target, the next grasp aims at the log below
    stacked = [(4.0, 1.0, True), (4.02, 1.0, False), (4.01, 1.01, True), (4.0, 1.0, True)]
    assert max_attempts_per_target(stacked) == 2


def test_grasp_outcomes_pair_each_grasp_with_its_tally():
    ev = lambda to, reason, kind="transition": SimpleNamespace(to_state=to, kind=kind, reason=reason)
    events = [ev("execute", "grasp at (4.00, 1.00, 0.20) yaw 0.1 quality 0.9"), ev("tally", "unloaded into the bunk"),
              ev("execute", "grasp at (4.10, 1.00, 0.20) yaw 0.1 quality 0.9"),
              ev("decide", "grasp missed: no log held (grapple_state)", "abort"),
              ev("execute", "a grasp here failed before", "retry"),
              ev("execute", "grasp at (-1.50, 2.00, 0.30) yaw 0.1 quality 0.9"), ev("tally", "unloaded into the bunk")]
    assert grasp_outcomes(events) == [(4.0, 1.0, True), (4.1, 1.0, False), (-1.5, 2.0, True)]
    ev = SimpleNamespace(cycle=3, reason="2 log(s) held (grapple_state)")
    grapple = SimpleNamespace(log_count=3)
    assert verdict(ev, grapple) == {"cycle": 3, "counted": 2, "held_truth": 3}
    sure = SimpleNamespace(cycle=5, reason="2 log(s) held (grapple_state, class probabilities 0.00 0.10 0.85 0.05 0.00)")
    assert verdict(sure, grapple) == {"cycle": 5, "counted": 2, "held_truth": 3,
                                      "probabilities": [0.0, 0.1, 0.85, 0.05, 0.0]}
    missed = SimpleNamespace(cycle=4, reason="grasp missed: no log held (grapple_state)")
    v = [verdict(ev, grapple), verdict(missed, SimpleNamespace(log_count=0)),
         verdict(missed, SimpleNamespace(log_count=1)), verdict(ev, SimpleNamespace(log_count=2))]
    assert verify_summary(v) == {"misses_empty": 1, "misses_holding": 1, "held_counted_right": 1, "held_counted": 2,
                                 "lost_before_bunk": 0}
    v[0]["arrived_truth"] = 1    # two of the three fell on the way to the bunk
    assert verify_summary(v)["lost_before_bunk"] == 1


def test_score_counts_the_bunk_and_the_reachable_logs_from_truth():
    scene = random_yard(7)
    b = desc.BUNK
    truth = T("loader_msgs/msg/LogArray")(header=codec.header(0.0), logs=[
        log(b.centre[0], b.centre[1], b.bed_height + 0.2),      # in the bunk
        log(4.0, 0.5),                                          # reachable, left (never seen)
        log(9.0, 0.0)])                                         # beyond reach
    inventory = T("loader_msgs/msg/Inventory")(header=codec.header(0.0), cycles=1, grasps_attempted=2,
                                               grasps_succeeded=1, logs_loaded=1, cycle_times=np.array([60.0]))
    latest = {"sim_truth_logs": truth, "inventory": inventory, "yard_map": yard_map()}
    finish = SimpleNamespace(reason="area clear: every sector seen empty since it last changed")
    r = score(scene, latest, 360.0, [], finish, 100.0, timed_out=False)
    assert (r["reachable_logs_truth"], r["logs_in_bunk_truth"], r["inventory_count"]) == (2, 1, 1)
    assert r["failures"]["never_seen"] == 1 and set(FAILURE_KINDS) <= set(r["failures"])
    assert r["area_clear_with_reachable_left"] and r["logs_per_sim_hour"] == 10.0
    assert [l["reason"] for l in r["left"]] == ["never_seen", "beyond reach (truth)"]


def test_a_log_the_crane_dropped_out_of_reach_is_a_loss_not_unreachable():
    scene = random_yard(7)
    start = T("loader_msgs/msg/LogArray")(header=codec.header(0.0), logs=[log(4.0, 0.5, id=1), log(9.0, 0.0, id=2)])
    end = T("loader_msgs/msg/LogArray")(header=codec.header(0.0), logs=[log(9.2, 0.0, id=1), log(9.0, 0.0, id=2)])
    inventory = T("loader_msgs/msg/Inventory")(header=codec.header(0.0), cycles=1, grasps_attempted=1,
                                               grasps_succeeded=1, logs_loaded=1, cycle_times=np.array([60.0]))
    latest = {"sim_truth_logs": end, "inventory": inventory, "yard_map": yard_map()}
    finish = SimpleNamespace(reason="yard done")
    scored = score(scene, latest, 360.0, [], finish, 100.0, timed_out=False, initial=start)
    assert scored["reachable_logs_truth"] == 1 and scored["failures"]["dropped_in_carry"] == 1
    assert score(scene, latest, 360.0, [], finish, 100.0, timed_out=False)["reachable_logs_truth"] == 0


def test_the_benchmark_refuses_no_yards_and_a_negative_seed():
    from sim.eval_yard import main
    for argv in (["--yards", "0"], ["--first-seed", "-1"]):
        with pytest.raises(SystemExit, match="--yards must be >= 1 and --first-seed >= 0"):
            main(argv)


def test_a_sigterm_becomes_systemexit_so_the_stack_is_stopped():
    before = signal.getsignal(signal.SIGTERM)
    try:
        stop_on_sigterm()
        with pytest.raises(SystemExit) as stopped:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(1.0)     # the handler runs at the next bytecode
        assert stopped.value.code == 128 + signal.SIGTERM
    finally:
        signal.signal(signal.SIGTERM, before)


def test_a_grasp_is_matched_to_the_true_log_it_aimed_at():
    def truth_log(x, y, z, yaw, d):
        return codec.msgtype("loader_msgs/msg/Log")(
            id=0, pose=codec.pose((x, y, z), (0.0, 0.0, 0.0, 1.0)), roll=0.0, pitch=0.0, yaw=yaw,
            length=2.6, diameter=d, confidence=1.0, visible_fraction=1.0)
    truth = codec.msgtype("loader_msgs/msg/LogArray")(
        header=codec.header(0.0, "base"),
        logs=[truth_log(4.0, 0.5, 0.06, 0.0, 0.11), truth_log(4.0, 0.5, 0.3, 1.5, 0.25), truth_log(6, 1, 0.1, 0, 0.2)])
    aimed = aimed_truth("grasp at (4.10, 0.52, 0.12) yaw 0.20 quality 0.64", truth)
    assert aimed["diameter"] == 0.11 and aimed["lateral_m"] == pytest.approx(0.02, abs=1e-3)
    assert aimed["along_m"] == pytest.approx(0.1, abs=0.01) and aimed["yaw_gap_deg"] == pytest.approx(11.5, abs=0.1)
    assert aimed["logs_over"] == 1
    assert aimed_truth("grasp missed", truth) == {}


def test_a_log_that_leaves_the_bunk_is_reported_with_the_phase_and_where_it_went():
    from schemas import codec
    from sim.eval_yard import bunk_losses
    T = codec.msgtype
    b = desc.BUNK

    def truth(t, x, z):
        log = T("loader_msgs/msg/Log")(id=7, pose=codec.pose((x, b.centre[1], z), (0.0, 0.0, 0.0, 1.0)), roll=0.0,
                                       pitch=0.0, yaw=0.0, length=2.5, diameter=0.2, confidence=1.0,
                                       visible_fraction=1.0)
        return T("loader_msgs/msg/LogArray")(header=codec.header(t, "base_link"), logs=[log])

    statuses = [T("loader_msgs/msg/MotionStatus")(header=codec.header(t), request_id=1, action=a, phase=ph,
                                                  state="running", reason="")
                for t, a, ph in ((1.0, "unload", "lower"), (3.0, "release", "open"))]
    above = b.bed_height + b.stake_height + 0.3     # carried over the stakes: not lying in the bunk
    frames = [truth(0.5, b.centre[0], above), truth(0.8, b.centre[0] + 1.9, above),
              truth(2.0, b.centre[0], b.bed_height + 0.1), truth(3.2, b.centre[0] + 1.5, b.bed_height + 0.05),
              truth(3.4, b.centre[0] + 1.9, 0.1), truth(4.0, b.centre[0] + 1.9, 0.1)]
    (lost,) = bunk_losses(frames, statuses)
    assert lost["log"] == 7 and lost["t"] == 3.4 and (lost["action"], lost["phase"]) == ("release", "open")
    assert lost["to"][2] == 0.1 and lost["from"][0] == round(b.centre[0] + 1.5, 2)


def test_the_bunk_fill_probe_refuses_a_negative_off_centre(capsys):
    from sim.probe_bunk_fill import main
    with pytest.raises(SystemExit):
        main(["--off-centre", "-0.5"])
    assert "--off-centre must not be negative, got -0.5" in capsys.readouterr().err


def test_the_bunk_fill_probe_refuses_logs_shorter_than_the_yards(capsys):
    from sim.probe_bunk_fill import main
    with pytest.raises(SystemExit) as exc:
        main(["--max-length", "2.0"])
    assert exc.value.code == 2 and "--max-length must be at least 2.5" in capsys.readouterr().err
