"""A small yard cleared by the whole stack as processes (the main job's code): the scan finds a log
60 deg off the home view, the counting service verifies and counts each load into the inventory,
the inventory is checked against the plant's truth, and a log out of reach is reported as left."""
from __future__ import annotations

import math
import re

import numpy as np
import pytest

from crane import description as desc
from sim.eval_yard import run_yard
from sim.scenes import LogSpec, Scene

AXIS_X = desc.DH_TABLE[0].a


def ground_log(i, bearing_deg, r, yaw, diameter=0.24):
    b = math.radians(bearing_deg)
    return LogSpec(i, 2.6, diameter, (AXIS_X + r * math.cos(b), r * math.sin(b), 0.5 * diameter + 0.002),
                   (0.0, 0.0, yaw), pile=i)


@pytest.mark.slow
def test_the_stack_clears_a_small_yard_and_counts_it(tmp_path):
    scene = Scene("yard_test", (ground_log(0, 5.0, 4.2, 0.4), ground_log(1, 62.0, 4.4, -0.7),
                                ground_log(2, 30.0, 7.8, 0.0)), "two logs in reach, one beyond", "test")
    # no recorder (its MCAP is the recorder tests' business), the crane camera at 320x180 (as the
    # loading-restart test) and the grapple camera at 2.5 frames a second (the counting service
    # ran its networks on 5 a second: 12 of the test's 90 CPU-s): this test alone kept both cores
    # busy (161 CPU-s in 88 s; 125 in 79 so); at the benchmark's speed 3, not the main job's 2: the
    # stack runs on the plant's clock
    record = run_yard(scene, tmp_path / "yard", seed=1, speed=3.0, timeout_s=420.0, record=False, echo=lambda *_: None,
                      overrides={"cameras": {"width": 320, "height": 180, "grapple_rate_hz": 2.5}}, harvest=True)
    assert record["finished"], (tmp_path / "yard" / "events.txt").read_text()[-3000:]
    # Both logs in the bunk is what the yard benchmark measures (a grasp misses now and then, more
    # on a loaded host); what the loop guarantees is that "area clear" is never said over a
    # reachable log, and that a log it could not load is reported as left
    if record["finish_reason"].startswith("area clear"):
        assert record["reachable_in_bunk_truth"] == record["reachable_logs_truth"], record["finish_reason"]
    else:
        assert record["finish_reason"].startswith("yard done, not clear") and "within reach left" in \
            record["finish_reason"], record["finish_reason"]
    # counted in the loop: the inventory is the sum of the counting service's verdicts and the
    # coordinator's recounts (a log seen fallen off the bunk comes off it), each verdict is what
    # the grapple truly held at the lift, and the inventory is the bunk's truth
    loads = [v for v in record["verdicts"] if "bunk_truth_after" in v]
    events = (tmp_path / "yard" / "events.txt").read_text()
    recounts = sum(int(n) for n in re.findall(r"recounted ([+-]\d+)", events))
    assert record["inventory_count"] == sum(v["counted"] for v in loads) + recounts >= 1, (record["verdicts"], events)
    assert all(v["counted"] == v["held_truth"] for v in loads), record["verdicts"]
    assert record["inventory_count"] == record["logs_in_bunk_truth"], record["verdicts"]
    assert record["reachable_logs_truth"] == 2 and record["reachable_in_bunk_truth"] >= 1
    assert any("beyond reach" in left for left in record["left_reported"]), record["left_reported"]
    assert record["max_attempts_per_target"] <= 2
    # the harvest: the grapple frames of each load facing the camera, labelled from the truth
    from models.counting.dataset import load
    frames = load(tmp_path / "yard" / "grapple_frames.npz")
    assert len(frames["count"]) == record["harvested_frames"] > 0
    assert set(frames["count"].tolist()) <= {v["held_truth"] for v in record["verdicts"]} | {0}
    # (the count is the truth nearest in time: a frame as a log slips may disagree with its labels)
    agree = [((labels == 2).sum() > 0) == (count > 0) for labels, count in zip(frames["labels"], frames["count"])]
    assert np.mean(agree) >= 0.9, agree
