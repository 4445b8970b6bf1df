"""The yard map (fusion over views, sectors, coverage from the camera model) and the bunk plan."""
from __future__ import annotations

import math

import numpy as np
import pytest

from cameras.coverage import CraneCameraCoverage, YardArea
from crane import description as desc
from schemas import codec
from services.coordinator import bunk
from services.coordinator.settings import Settings
from services.coordinator.yard_map import YardMap

T = codec.msgtype
AXIS_X = desc.DH_TABLE[0].a


def log(x, y, yaw=0.0, z=0.15, i=0):
    return T("loader_msgs/msg/Log")(
        id=i, pose=codec.pose((x, y, z), (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))), roll=0.0,
        pitch=0.0, yaw=yaw, length=2.6, diameter=0.25, confidence=0.9, visible_fraction=1.0)


def view(t, logs):
    return T("loader_msgs/msg/LogArray")(header=codec.header(t, "base_link"), logs=list(logs))


def at_bearing(deg, r=4.5):
    b = math.radians(deg)
    return AXIS_X + r * math.cos(b), r * math.sin(b)


@pytest.fixture(scope="module")
def fresh_map():
    built = YardMap.from_settings(Settings())

    def make():
        built.clear()
        return built
    return make


def sees(m: YardMap, xy, slew) -> bool:
    return bool(m.coverage.visible(np.array([[xy[0], xy[1], 0.0]]), slew)[0])


def test_two_overlapping_views_give_one_log(fresh_map):
    m = fresh_map()
    xy = at_bearing(20.0)
    assert sees(m, xy, 0.0) and sees(m, xy, math.radians(40.0))
    m.observe(view(1.0, [log(*xy, 0.3)]), 0.0, 1.0)
    m.observe(view(2.0, [log(xy[0] + 0.2, xy[1] - 0.1, 0.35)]), math.radians(40.0), 2.0)   # seen again, a bit off
    (entry,) = m.targets()
    assert entry.seen == 2 and entry.log.pose.position.x == pytest.approx(xy[0] + 0.2)


def test_a_removed_log_disappears_and_a_moved_one_is_updated(fresh_map):
    m = fresh_map()
    a, b = at_bearing(0.0), at_bearing(25.0)
    m.observe(view(1.0, [log(*a), log(*b)]), 0.0, 1.0)
    ids = sorted(e.id for e in m.targets())
    # b rolled 0.45 m, a was taken away: a is missed (once, twice), b is re-observed in place
    moved = (b[0] + 0.45, b[1])
    notes = m.observe(view(2.0, [log(*moved)]), 0.0, 2.0)
    assert any("moved" in n for n in notes)
    assert len(m.targets()) == 2
    m.observe(view(3.0, [log(*moved)]), 0.0, 3.0)
    (left,) = m.targets()
    assert left.id == ids[1] and left.log.pose.position.x == pytest.approx(moved[0])


def test_the_pile_just_grasped_needs_one_miss_and_an_unseen_log_is_kept(fresh_map):
    m = fresh_map()
    a, b = at_bearing(0.0), at_bearing(5.0, 3.5)
    m.observe(view(1.0, [log(*a), log(*b)]), 0.0, 1.0)
    ids = [e.id for e in m.targets()]
    m.grasped_at(a, ids, 2.0)
    m.observe(view(3.0, [log(*b)]), 0.0, 3.0)
    assert [e.id for e in m.targets()] == [ids[1]]
    # a log where this view cannot see is not missed by it
    far = at_bearing(-50.0, 6.0)
    m.observe(view(4.0, [log(*far)]), math.radians(-60.0), 4.0)
    m.observe(view(5.0, [log(*b)]), 0.0, 5.0)
    assert not sees(m, far, 0.0) and len(m.targets()) == 2


def test_logs_out_of_reach_are_left_with_the_reason(fresh_map):
    m = fresh_map()
    out = at_bearing(10.0, 7.6)
    m.observe(view(1.0, [log(*out), log(*at_bearing(0.0))]), 0.0, 1.0)
    (left,) = m.left()
    assert left.left_reason.startswith("beyond reach: 7.6 m") and len(m.targets()) == 1
    (line,) = m.left_report()
    assert "7.6 m out: beyond reach" in line


def test_scan_plan_sees_the_whole_area_from_the_camera_model(fresh_map):
    m = fresh_map()
    plan = m.scan_plan(0.0)
    assert 2 <= len(plan) <= 5
    seen = np.zeros(len(m.points), bool)
    for slew in plan:
        seen |= m.coverage.visible(m.points, slew)
    assert seen.all()
    # a pile 60 deg off the home bearing, on either side, lies in the scanned area
    for deg in (60.0, -60.0):
        assert any(sees(m, at_bearing(deg), s) for s in plan)
        assert not sees(m, at_bearing(deg), 0.0) or deg > 0   # right of home is out of the home view
    # the boom hides part of the ground: coverage knows it
    home = CraneCameraCoverage(desc.HOME_JOINTS, 10.0)
    pts = YardArea((2.4, 7.2)).points()
    import cameras.coverage as coverage
    radius, coverage.BOOM_RADIUS_M = coverage.BOOM_RADIUS_M, 0.0
    try:
        unhidden = home.visible(pts, 0.0)
    finally:
        coverage.BOOM_RADIUS_M = radius
    assert (unhidden & ~home.visible(pts, 0.0)).sum() > 10


def test_area_clear_needs_every_sector_seen_empty_since_it_changed(fresh_map):
    m = fresh_map()
    plan = m.scan_plan(0.0)
    for k, slew in enumerate(plan[:-1]):
        m.observe(view(k + 1.0, []), slew, k + 1.0)
    assert not m.area_clear() and m.stale_sectors().any()
    m.observe(view(10.0, []), plan[-1], 10.0)
    assert m.area_clear()
    m.grasped_at(at_bearing(0.0), [], 11.0)   # something happened there: see it again
    assert not m.area_clear()
    m.observe(view(12.0, []), m.look_for_stale(0.0), 12.0)
    assert m.area_clear()


def test_map_message_round_trips(fresh_map):
    m = fresh_map()
    m.observe(view(1.0, [log(*at_bearing(0.0)), log(*at_bearing(10.0, 7.7))]), 0.0, 1.0)
    msg = codec.decode(codec.encode(m.message(1.0)), "loader_msgs/msg/YardMap")
    assert len(msg.logs) == 1 and len(msg.left) == 1 and msg.left_reasons[0].startswith("beyond reach")
    assert len(msg.sector_bearings) == len(msg.sector_clear) == len(msg.sector_seen) and not msg.area_clear


def test_bunk_loads_are_placed_apart_and_layered_until_full():
    b = desc.BUNK
    d, loaded, drops = 0.25, 0, []
    for k in range(60):
        drop = bunk.next_drop(loaded, k, d, 2, 0.5)
        if drop is None:
            break
        drops.append(drop)
        loaded += 2
    assert drops and drop is None, "a bunk takes a finite load"
    assert bunk.fill_height(loaded, d) + d > b.stake_height - 2 * d   # full means nearly at the stakes
    inner = 0.5 * b.width - b.stake_section
    for drop in drops:
        x, y, z = drop.point
        assert abs(y - b.centre[1]) + d < inner            # the load clears the stakes
        assert z - d >= b.bed_height + drop.fill_height    # and the logs already there
    # consecutive loads go to different places across the bed, and the same lane rises
    lanes = [round(dr.point[1], 3) for dr in drops[:3]]
    assert len(set(lanes)) == 3 and min(np.diff(sorted(lanes))) >= 0.1
    # the fully opened tongs' tips stay clear of the stakes at every lane
    g = desc.GRAPPLE
    tip = g.tip_across(g.angle_for_opening(g.opening_max_cm)) + 0.5 * g.tong_thickness
    assert all(abs(y - b.centre[1]) + tip < inner for y in lanes)
    same_lane = [dr.point[2] for dr in drops[::3]]
    assert all(np.diff(same_lane) >= 0) and same_lane[-1] > same_lane[0]


def test_logs_loaded_in_the_bunk_are_not_mapped_but_one_on_the_ground_beside_or_under_it_is(fresh_map):
    m = fresh_map()
    b = desc.BUNK
    side_y = b.centre[1] + 0.5 * b.width + 0.1          # on the ground against the side stakes
    loaded = log(b.centre[0], b.centre[1], z=b.bed_height + 0.15, i=1)
    beside = log(b.centre[0], side_y, z=0.12, i=2)
    under = log(b.centre[0] + 0.9, b.centre[1], z=0.12, i=3)
    m.observe(view(1.0, [loaded, beside, under]), -1.4, 1.0)
    mapped = sorted((round(e.xy[0], 2), round(e.xy[1], 2)) for e in m.entries.values())
    assert mapped == sorted([(round(b.centre[0], 2), round(side_y, 2)), (round(b.centre[0] + 0.9, 2), b.centre[1])])


def test_the_logs_loaded_fill_the_bunk_by_their_own_diameter():
    # six 0.2 m logs loaded; the next pile seen as 0.45 m logs (two merged): the bunk has room
    assert bunk.next_drop(6, 3, 0.45, 2, 0.85) is None   # as if the six were that thick
    drop = bunk.next_drop(6, 3, 0.45, 2, 0.85, fill_diameter=0.2)
    assert drop is not None and drop.fill_height == pytest.approx(bunk.fill_height(6, 0.2))


def test_a_loaded_logs_end_past_the_bunk_is_not_mapped_but_a_log_on_the_ground_there_is():
    from services.coordinator.yard_map import in_bunk
    b = desc.BUNK
    T = codec.msgtype

    def log_at(x, y, z):
        return T("loader_msgs/msg/Log")(id=0, pose=codec.pose((x, y, z), (0.0, 0.0, 0.0, 1.0)), roll=0.0, pitch=0.0,
                                        yaw=0.0, length=1.0, diameter=0.25, confidence=0.9, visible_fraction=0.4)
    end = b.centre[0] + 0.5 * b.length + 0.25            # 0.25 m past the bed's end (yard seed 204)
    assert in_bunk(log_at(end, b.centre[1] + 0.55, b.bed_height + 0.1))
    assert not in_bunk(log_at(end, b.centre[1] + 0.55, 0.12))          # on the ground there: mapped
    assert not in_bunk(log_at(b.centre[0], b.centre[1] + 0.5 * b.width + 0.5, b.bed_height + 0.1))   # beside it


def test_a_log_leaning_off_the_bunk_is_not_loaded_but_one_tilted_on_top_of_the_load_is():
    from services.coordinator.yard_map import LEANING_ON_BUNK, fallen_at_bunk, in_bunk
    b = desc.BUNK
    T = codec.msgtype

    def log_at(x, y, z, pitch):
        return T("loader_msgs/msg/Log")(id=0, pose=codec.pose((x, y, z), (0.0, 0.0, 0.0, 1.0)), roll=0.0,
                                        pitch=pitch, yaw=0.0, length=2.6, diameter=0.25, confidence=0.9,
                                        visible_fraction=0.8)
    # what perception reported of logs the plant tipped over a bolster (probe, seed 3)
    for x, y, z, pitch in ((0.03, -3.08, 0.92, 0.68), (1.0, -3.82, 0.87, -0.59), (-0.69, -4.19, 0.87, -0.65)):
        leaning = log_at(x, y, z, pitch)
        assert not in_bunk(leaning) and fallen_at_bunk(leaning) == LEANING_ON_BUNK
    on_top = log_at(b.centre[0], b.centre[1], b.bed_height + 0.5, 0.5)     # tilted across a high layer
    level = log_at(b.centre[0] + 1.5, b.centre[1], b.bed_height + 0.1, 0.05)
    assert in_bunk(on_top) and in_bunk(level) and fallen_at_bunk(on_top) == ""


def test_a_log_fallen_at_the_bunk_stays_left_when_later_views_miss_it(fresh_map):
    # yard seeds 216 and 219: a log leaning on the bunk, hidden by the loads put there after it,
    # was dropped from the map as gone, and the job ended "area clear" with it still there
    from services.coordinator.yard_map import LEANING_ON_BUNK, UNDER_BUNK
    m = fresh_map()
    b = desc.BUNK
    leaning = log(b.bolster_x[0] - 0.3, b.centre[1] - 0.5, z=0.88)
    leaning.pitch = -0.6
    under_once = log(b.centre[0] + 0.3, b.centre[1] + 0.2, z=0.1)
    bunk_view = -math.pi / 2
    assert sees(m, (b.centre[0], b.centre[1]), bunk_view)
    m.observe(view(1.0, [leaning, under_once]), bunk_view, 1.0)
    assert sorted(e.left_reason for e in m.left()) == sorted([LEANING_ON_BUNK, UNDER_BUNK])
    for t in (2.0, 3.0, 4.0):
        m.observe(view(t, []), bunk_view, t)
    (kept,) = m.left()
    assert kept.left_reason == LEANING_ON_BUNK and m.targets() == []


def test_a_sight_line_through_a_box_is_hidden_behind_it():
    from cameras.coverage import behind_box
    eye, lo, hi = (0.0, 0.0, 3.0), (0.0, -4.6, 1.0), (1.2, -2.6, 1.5)
    points = [(0.6, -6.0, 0.1), (0.6, -8.0, 0.0), (0.6, -3.0, 1.2), (0.6, -2.0, 0.0), (3.0, 3.0, 0.0)]
    assert behind_box(np.array(points), eye, lo, hi).tolist() == [True, True, False, False, False]


def test_a_pile_behind_the_loaded_bunk_is_kept_while_no_look_can_see_it(fresh_map):
    # yard seed 903: three logs 6.1 m out behind the bunk, mapped in the scan, went "gone" once
    # loads in the bunk hid them, and the job said "area clear" over them
    m = fresh_map()
    b = desc.BUNK
    behind = (b.centre[0] + 0.5, -6.1)
    bunk_view = float(m.look_slews[np.argmax([sees(m, behind, sl) for sl in m.look_slews])])
    m.observe(view(1.0, [log(*behind, math.pi / 2)]), bunk_view, 1.0)
    (entry,) = m.targets()
    m.set_bunk_load(b.bed_height + 0.5)              # two layers of logs: the ground behind is hidden
    assert m.hidden_from_every_look(behind)
    for t in (2.0, 3.0, 4.0):
        m.observe(view(t, []), bunk_view, t)
    assert [e.id for e in m.targets()] == [entry.id]
    hidden = m.sectors.hidden
    assert hidden.any() and not m.sectors.stale_points()[hidden].any()
    assert m.grasps_unseen_since() == []
    m.grasped_at(behind, [entry.id], 5.0, held=1)     # grasped and counted: no view will miss it
    assert m.targets() == []
    # but no view can tell what the grasp left there either (yard seed 911: a thin log never mapped)
    assert [tuple(xy) for xy in m.grasps_unseen_since()] == [behind]
    m.set_bunk_load(None)
    assert not m.sectors.hidden.any() and m.grasps_unseen_since() == []
    m.observe(view(6.0, []), bunk_view, 6.0)        # seen again (the load gone): nothing left unseen
    m.set_bunk_load(b.bed_height + 0.5)
    assert m.grasps_unseen_since() == []


def test_a_target_that_moved_out_of_reach_is_marked_as_moved_by_the_crane(fresh_map):
    # yard seed 600: grasps at a pile near the end of the slewing range pushed two of its logs past
    # it; a log lying out of reach from the start is the yard's, not marked
    m = fresh_map()
    near, beyond = at_bearing(0.0, 6.5), at_bearing(20.0, 7.6)
    m.observe(view(1.0, [log(*near, math.pi / 2), log(*beyond, math.pi / 2)]), 0.0, 1.0)
    assert len(m.targets()) == 1 and len(m.left()) == 1 and not m.left()[0].moved_out
    pushed = at_bearing(0.0, 7.0)              # 0.5 m: the same log, moved
    m.observe(view(2.0, [log(*pushed, math.pi / 2), log(*beyond, math.pi / 2)]), 0.0, 2.0)
    assert m.targets() == []
    moved = [e for e in m.left() if e.moved_out]
    assert len(moved) == 1 and moved[0].log.pose.position.x == pytest.approx(pushed[0])
    assert sum("dropped or pushed out of reach" in line for line in m.left_report()) == 1


def test_a_log_reported_twice_in_one_view_is_mapped_once_and_a_stacked_pair_twice(fresh_map):
    # yard seed 608: one log leaning on the bunk came twice in a view, 1 cm apart, and was taken
    # off the inventory twice
    m = fresh_map()
    a, b = at_bearing(0.0), at_bearing(30.0)
    u = np.array([math.cos(0.3), math.sin(0.3)])
    twice = [log(*a, 0.3, i=0), log(a[0] + 0.01, a[1] - 0.01, 0.31, i=1),
             log(*(np.asarray(a) + 0.8 * u), 0.3, i=2)]          # and a piece of it, further along
    stacked = [log(*b, 0.3, z=0.13, i=3), log(*b, 0.3, z=0.38, i=4)]
    end_to_end = [log(*c, 0.3, i=5) for c in (at_bearing(-30.0) - 1.35 * u, at_bearing(-30.0) + 1.35 * u)]
    m.observe(view(1.0, twice + stacked + end_to_end), 0.0, 1.0)
    assert len(m.entries) == 1 + 2 + 2
