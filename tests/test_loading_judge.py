"""Judgement rules of the loading evaluations (thesis 4.3 categories, 4.5.2 classes)."""
from __future__ import annotations

import math

from sim.eval_loading import parse_range
from sim.loading_judge import (TrueLog, axis_angle_deg, classify_plan, held_log_ids, judge_attempt,
                               lies_under, lowest_point)
from sim.scenes import table43_scene
from sim.deployment import dump_toml, in_bunk
from sim.main_job import job_scene


def log(i, x, y, z=0.15, yaw=0.0, length=2.6, d=0.3, pitch=0.0):
    return TrueLog(i, (x, y, z), yaw, pitch, length, d)


def lifted(l, dz=2.0):
    return TrueLog(l.id, (l.centre[0], l.centre[1], l.centre[2] + dz), l.yaw, l.pitch, l.length, l.diameter)


def test_axis_angle_is_modulo_pi():
    assert axis_angle_deg(0.1, 0.1 + math.pi) < 1e-9
    assert abs(axis_angle_deg(0.0, math.pi / 2) - 90.0) < 1e-9
    assert abs(axis_angle_deg(3.0, -3.0) - math.degrees(2 * math.pi - 6.0)) < 1e-9


def test_centre_grasp_aligned_is_optimal():
    a = log(0, 4.0, 0.0)
    v = judge_attempt([a], [lifted(a)], [0], (4.1, 0.02, 0.15), 0.2, [a])
    assert v.success and v.category == "O", v


def test_grasp_near_an_end_is_non_intuitive():
    a = log(0, 4.0, 0.0)
    v = judge_attempt([a], [lifted(a)], [0], (4.9, 0.0, 0.15), 0.0, [a])
    assert v.category == "NI" and "nearer an end" in v.reasons[0]


def test_misaligned_yaw_is_ma_and_segmentation_error_takes_precedence():
    a = log(0, 4.0, 0.0)
    v = judge_attempt([a], [lifted(a)], [0], (4.0, 0.0, 0.15), math.radians(40), [a])
    assert v.category == "MA"
    bad_estimate = log(0, 4.0, 0.0, yaw=math.radians(40))
    v = judge_attempt([a], [lifted(a)], [0], (4.0, 0.0, 0.15), math.radians(40), [bad_estimate])
    assert v.category == "SE" and any("yaw off" in r for r in v.reasons)
    # a good grasp stays optimal even when the estimate is off (SE only explains sub-optimal ones)
    v = judge_attempt([a], [lifted(a)], [0], (4.0, 0.0, 0.15), 0.0, [])
    assert v.category == "O"


def test_grasping_the_log_under_another_is_non_intuitive():
    bottom = log(0, 4.0, 0.0, z=0.15)
    top = log(1, 4.0, 0.0, z=0.44, yaw=math.pi / 2)
    assert lies_under(bottom, top) and not lies_under(top, bottom)
    v = judge_attempt([bottom, top], [lifted(bottom), top], [0], (4.0, 0.0, 0.15), 0.0, [bottom, top])
    assert v.category == "NI" and "lay under log 1" in v.reasons[0]
    v = judge_attempt([bottom, top], [lifted(bottom), lifted(top)], [0, 1], (4.0, 0.0, 0.15), 0.0, [bottom, top])
    assert v.category == "O"


def test_nothing_held_or_touching_the_ground_fails():
    a = log(0, 4.0, 0.0)
    assert not judge_attempt([a], [a], [], (4.0, 0.0, 0.1), 0.0, [a]).success
    tilted = TrueLog(0, (4.0, 0.0, 1.0), 0.0, math.radians(50), 3.0, 0.3)   # one end down on the ground
    assert lowest_point(tilted) < 0.03
    v = judge_attempt([a], [tilted], [0], (4.0, 0.0, 0.1), 0.0, [a])
    assert not v.success and "touches the ground" in v.reasons[0]


def test_held_logs_are_the_ones_that_rose():
    a, b = log(0, 4.0, 0.0), log(1, 4.0, 0.5)
    assert held_log_ids([a, b], [lifted(a), lifted(b, 0.2)]) == [0]


def test_table_411_classes():
    a = log(0, 4.0, 0.0, length=3.0, d=0.2)
    assert classify_plan(a, (4.2, 0.0), 0.1) == ("O", "O")
    assert classify_plan(a, (5.0, 0.0), 0.1) == ("NI", "NI-L")
    assert classify_plan(a, (4.0, 0.0), math.radians(45)) == ("NI", "NI-A")
    assert classify_plan(a, (4.0, 0.0), math.radians(80)) == ("F", "F-A")
    assert classify_plan(a, (4.0, 0.5), 0.0) == ("F", "F-L")
    assert classify_plan(a, (5.6, 0.0), 0.0) == ("F", "F-L")


def test_helpers():
    assert parse_range("1-3,7") == [1, 2, 3, 7]
    assert "[a]\nx = 1\n\n[a.b]\ny = [1, 2]\n" in dump_toml({"a": {"x": 1, "b": {"y": [1, 2]}}})
    assert in_bunk((0.6, -3.6, 1.2), 1.08) and not in_bunk((4.0, 0.0, 0.15), 0.03)


def test_a_log_tipped_over_a_bolster_with_an_end_on_the_ground_is_not_in_the_bunk():
    import math
    from crane import description as desc
    from sim.deployment import lowest_z, truth_in_bunk
    from schemas import codec
    b = desc.BUNK
    def log(z, pitch_deg, length=2.8, diameter=0.2):
        return codec.msgtype("loader_msgs/msg/Log")(
            id=0, pose=codec.pose((float(b.centre[0]), float(b.centre[1]), z), (0.0, 0.0, 0.0, 1.0)), roll=0.0,
            pitch=math.radians(pitch_deg), yaw=0.0, length=length, diameter=diameter, confidence=1.0,
            visible_fraction=1.0)
    assert truth_in_bunk(log(b.bed_height + 0.1, 0.0))          # on the bed
    assert truth_in_bunk(log(b.bed_height + 0.3, 15.0))         # tilted over the load under it
    # as the plant leaves one whose centre of mass went past a bolster: 36 deg, centroid 0.88 m
    assert not truth_in_bunk(log(0.88, 36.0))
    assert lowest_z(0.88, math.sin(math.radians(36.0)), 2.8, 0.2) < 0.15
    assert lowest_z(1.0, 0.0, 2.8, 0.2) == 0.9
    scene = job_scene(5, 3)
    assert 1 <= len(scene.logs) <= 3
    assert len(table43_scene(4, 2, 0).logs) >= 2
