"""Clearing a whole yard: look (slew the camera to another sector), unload at a requested drop
point, a transfer that starts lifted beside the bunk, and refusal reasons the coordinator can
classify; on MotionPlanner and over Zenoh."""
from __future__ import annotations

import math
import queue
import threading
import time

import numpy as np
import pytest

from crane import description as desc
from crane.kinematics import grapple_yaw
from services.trajectory.motions import OPEN, MotionPlanner, RefusedError
from services.trajectory.planner import PlanningError, plan_path
from services.trajectory.settings import Settings
from tests import procs
from tests.test_trajectory_service import fast_config, follow, request, wait_for  # noqa: F401 (fixture)

JOINTS = desc.ACTUATED_JOINTS
SLEW = JOINTS.index("slew")
B = desc.BUNK
# Seen in the field: a load lifted to lift height next to the bunk, across it, its end 3 cm
# from the load space ("transfer: start is in collision: carried_load-bunk_load_space 0.03 m").
BESIDE_BUNK = ((2.0, -5.6, 2.2), math.pi / 2)


@pytest.fixture(scope="module")
def planner():
    return MotionPlanner(Settings())


def dense(path, dt=0.05):
    return [path.sample(t)[0] for t in np.arange(0.0, path.duration, dt)] + [path.end]


def lifted(planner):
    return planner.grasp(planner.home_joints, (4.0, 0.5, 0.15), 0.3)[-1].end


# --- look


def test_look_slews_the_home_pose_without_touching_the_tongs(planner):
    start = lifted(planner)
    steps = planner.plan("look", start, (0.0, 0.0, 0.0), -0.9)
    assert [s.phase for s in steps] == ["look"]
    assert all(s.grapple is None for s in steps)
    goal = planner.home_joints.copy()
    goal[SLEW] = -0.9
    np.testing.assert_allclose(steps[-1].end, goal)   # boom and rotator at home
    assert all(planner.free.is_valid(q) for q in dense(steps[0].path))


@pytest.mark.parametrize("wanted, slew", [(5.0, desc.JOINT_LIMITS["slew"][1]),
                                          (-5.0, desc.JOINT_LIMITS["slew"][0])])
def test_look_beyond_the_slew_range_is_clamped(planner, wanted, slew):
    assert planner.plan("look", planner.home_joints, None, wanted)[-1].end[SLEW] == pytest.approx(slew)


def test_look_at_a_non_finite_slew_is_refused(planner):
    with pytest.raises(RefusedError, match="look slew is not finite"):
        planner.plan("look", planner.home_joints, None, float("nan"))


# --- unload at a drop point


def test_face_turns_the_held_load_to_the_crane_camera_where_it_hangs(planner):
    start = lifted(planner)
    (step,) = planner.plan("face", start, None, 0.0)
    assert step.phase == "face" and step.grapple is None
    facing = step.end
    centre = planner.centre(facing)
    np.testing.assert_allclose(centre, planner.centre(start), atol=0.02)   # only the rotator turns
    camera = planner.crane.camera_pose({"slew": float(facing[SLEW])})[:3, 3]
    sight = math.atan2(centre[1] - camera[1], centre[0] - camera[0])
    assert abs(math.remainder(grapple_yaw(dict(zip(JOINTS, facing))) - sight, math.pi)) < 1e-6


def test_legacy_unload_drops_at_the_bed_centre(planner):
    s = planner.settings
    steps = planner.plan("unload", lifted(planner), (0.0, 0.0, 0.0), 0.7)   # the yaw is ignored
    drop = steps[1].end
    np.testing.assert_allclose(planner.centre(drop), (*B.centre, B.bed_height + s.bunk_drop_height_m), atol=1e-6)
    assert abs(math.remainder(grapple_yaw(dict(zip(JOINTS, drop))) - s.bunk_yaw, math.pi)) < 1e-6


@pytest.mark.parametrize("point, yaw, over_z", [
    ((1.3, -4.2, 1.4), 0.3, B.bed_height + 2.4),   # low: over at the transfer height
    ((0.0, -3.1, 3.0), -0.2, 3.0 + 0.6),           # on a high load: 0.6 m above the point
])
def test_unload_lowers_to_the_requested_point_and_a_release_opens_there(planner, point, yaw, over_z):
    steps = planner.plan("unload", lifted(planner), point, yaw)
    assert [s.phase for s in steps] == ["transfer", "lower"]   # held there, to be counted
    assert all(s.grapple is None for s in steps)
    over, drop = steps[0].end, steps[1].end
    np.testing.assert_allclose(planner.centre(over), (point[0], point[1], over_z), atol=1e-6)
    np.testing.assert_allclose(planner.centre(drop), point, atol=1e-6)
    assert abs(math.remainder(grapple_yaw(dict(zip(JOINTS, drop))) - yaw, math.pi)) < 1e-6
    tol = planner.settings.straight_line_tolerance_m
    xy = np.array([planner.centre(q)[:2] for q in dense(steps[1].path)])
    assert np.max(np.linalg.norm(xy - point[:2], axis=1)) < 2.5 * tol   # lowered vertically
    assert all(planner.loaded.is_valid(q) for q in dense(steps[0].path))
    release = planner.plan("release", drop)
    assert [s.phase for s in release] == ["open", "return", "return"]
    assert release[0].grapple == OPEN
    np.testing.assert_allclose(planner.centre(release[1].end), planner.centre(over), atol=0.02)
    np.testing.assert_allclose(release[-1].end, planner.home_joints)


@pytest.mark.parametrize("point, reason", [
    ((2.0, -3.6, 1.5), "outside the bunk's bed"),                  # past its end
    ((0.6, -2.65, 1.5), "outside the bunk's bed"),                 # over a stake
    ((0.6, -3.6, 0.9), r"below the bunk's bed \(1.00 m\)"),
    ((0.6, float("nan"), 1.5), "unload point is not finite"),
])
def test_unload_point_off_the_bed_is_refused(planner, point, reason):
    with pytest.raises(RefusedError, match=reason):
        planner.plan("unload", lifted(planner), point, 0.0)


def test_unload_point_on_the_bed_edge_is_accepted(planner):
    edge = (B.centre[0] + 0.5 * B.length, B.centre[1] + 0.5 * B.width - B.stake_section, 1.5)
    np.testing.assert_allclose(planner.centre(planner.unload(lifted(planner), edge)[1].end), edge, atol=1e-6)


def test_drop_approach_must_not_be_negative():
    with pytest.raises(ValueError, match="drop_approach_m"):
        Settings(drop_approach_m=-0.1)


# --- a start in collision rises until it is clear


def test_transfer_lifted_beside_the_bunk_rises_clear_first(planner):
    start = planner.ik(*BESIDE_BUNK, 0.0, "beside the bunk")
    assert planner.loaded.violations(start) == ["carried_load-bunk_load_space 0.03 m < 0.10 m"]
    with pytest.raises(PlanningError, match="start is in collision"):   # what was refused before
        plan_path(planner.loaded, start, planner.unload(planner.home_joints)[0].end)
    transfer = planner.unload(start)[0].path
    centres = np.array([planner.centre(q) for q in transfer.waypoints])
    clear = next(k for k, q in enumerate(transfer.waypoints) if planner.loaded.is_valid(q))
    # straight up, above the lift height (clear of the load space's margin), then planned
    np.testing.assert_allclose(centres[:clear + 1, :2], np.tile(BESIDE_BUNK[0][:2], (clear + 1, 1)), atol=0.05)
    assert centres[clear, 2] >= planner.settings.lift_height_m + 0.2 - 1e-6
    rest = transfer.waypoints[clear:]
    assert all(planner.loaded.is_valid(a + u * (b - a)) for a, b in zip(rest[:-1], rest[1:])
               for u in np.linspace(0, 1, 20))


def test_start_that_cannot_rise_clear_is_refused_as_a_collision(planner):
    # in the bunk next to its crane-side stakes, where the boom cannot lift the grapple out
    start = planner.ik((0.36, -3.04, 1.02), -0.51, 0.0, "in the bunk")
    with pytest.raises(RefusedError, match="return home: start is in collision: .*; no pose straight above it"):
        planner.home(start)


# --- refusal reasons the coordinator can classify


@pytest.mark.parametrize("target", [(9.0, 0.0, 0.2), (-3.0, -0.5, 0.2), (0.2, 0.0, 0.2), (1.0, 0.0, 0.2)])
def test_ik_refusals_say_unreachable(planner, target):
    with pytest.raises(RefusedError, match="unreachable"):
        planner.grasp(planner.home_joints, target, 0.3)


def test_collision_refusals_say_collision(planner):
    with pytest.raises(RefusedError, match="above-target pose in collision"):   # the tongs in the load space
        planner.grasp(planner.home_joints, (1.8, -3.6, 0.9), 0.0)
    inside = planner.ik((B.centre[0], B.centre[1], B.bed_height + 0.3), 0.0, 0.0, "bunk")
    with pytest.raises(PlanningError, match="collision"):
        plan_path(planner.free, planner.home_joints, inside)


# --- over Zenoh


def test_unload_at_a_point_from_beside_the_bunk_then_look(zenoh_ns, fast_config):
    planner = MotionPlanner(Settings())
    start = planner.ik(*BESIDE_BUNK, 0.0, "beside the bunk")   # in collision as it starts
    zs = procs.session()
    stop = threading.Event()
    crane = threading.Thread(target=follow, args=(zs, stop, start), daemon=True)
    try:
        _, statuses = procs.typed_sub(zs, "motion_status")
        _, setpoints = procs.typed_sub(zs, "joint_setpoints")
        _, grapple = procs.typed_sub(zs, "grapple_command")
        crane.start()
        with procs.running("services.trajectory", zsession=zs):
            send = procs.typed_pub(zs, "motion_request").wait_matched()
            send(request(1, "unload", 2.0, -3.6, 1.5))
            refused, _ = wait_for(statuses, lambda m: m.request_id == 1, 10)
            assert refused.state == "refused" and "outside the bunk's bed" in refused.reason

            send(request(2, "unload", 1.2, -4.0, 1.3, 0.2))
            done, seen = wait_for(statuses, lambda m: m.request_id == 2 and m.state != "running", 60)
            assert done.state == "done", done.reason
            assert [m.phase for m in seen if m.request_id == 2 and m.state == "running"] == ["transfer", "lower"]
            assert grapple.empty()   # still held over the bunk

            send(request(5, "release"))
            done, seen = wait_for(statuses, lambda m: m.request_id == 5 and m.state != "running", 60)
            assert done.state == "done", done.reason
            assert [m.phase for m in seen if m.request_id == 5 and m.state == "running"] == ["open", "return"]
            assert grapple.get(timeout=2).command == OPEN and grapple.empty()

            send(request(3, "look", yaw=float("nan")))
            refused, _ = wait_for(statuses, lambda m: m.request_id == 3, 10)
            assert refused.state == "refused" and "not finite" in refused.reason

            send(request(4, "look", yaw=1.0))
            done, seen = wait_for(statuses, lambda m: m.request_id == 4 and m.state != "running", 40)
            assert done.state == "done", done.reason
            assert [m.phase for m in seen if m.request_id == 4 and m.state == "running"] == ["look"]
            assert grapple.empty()   # the tongs keep what they were doing
            time.sleep(0.2)
            last = None
            while True:
                try:
                    last = setpoints.get_nowait()
                except queue.Empty:
                    break
            goal = planner.home_joints.copy()
            goal[SLEW] = 1.0
            np.testing.assert_allclose(last.position, goal, atol=1e-6)
    finally:
        stop.set()
        crane.join(timeout=2)
        zs.close()


def test_a_release_far_out_rises_as_high_as_the_crane_reaches(planner):
    # opened over a pile 6.9 m out after a miss: 3.4 m up is beyond reach there
    far = planner.grasp(planner.home_joints, (3.3, -5.8, 0.15), -0.8)[-1].end
    steps = planner.plan("release", far, return_slew=-1.0)
    assert [s.phase for s in steps] == ["open", "return", "return"]
    risen = planner.centre(steps[1].end)
    assert planner.centre(far)[2] - 1e-6 <= risen[2] < desc.BUNK.bed_height + planner.settings.bunk_transfer_height_m


def test_a_release_at_the_edge_of_reach_with_nothing_in_reach_above_opens_and_returns(planner):
    # yard seed 1027: after a miss 6.6 m out, the measured pose sagged a hair outward and no point
    # straight above it was in reach: the release was refused and the tongs stayed shut
    far = planner.grasp(planner.home_joints, (1.46, -6.41, 0.24), -0.39)[-1].end
    sagged = far.copy()
    sagged[JOINTS.index("main_boom")] -= 0.01
    x, y, z = planner.centre(sagged)
    with pytest.raises(RefusedError, match="unreachable"):      # no height above it in reach
        planner.highest((x, y), 3.4, z, grapple_yaw(dict(zip(JOINTS, sagged))), sagged[4], "rise")
    steps = planner.plan("release", sagged, return_slew=-1.4)
    assert [s.phase for s in steps] == ["open", "return"] and steps[0].grapple == OPEN
    np.testing.assert_allclose(steps[-1].end, planner.look_pose(-1.4))


def test_release_can_return_to_a_look_pose_instead_of_home(planner):
    lowered = planner.plan("unload", lifted(planner), (1.2, -4.0, 1.6), 0.0)[-1].end
    steps = planner.plan("release", lowered, return_slew=0.6)
    goal = planner.home_joints.copy()
    goal[SLEW] = 0.6
    np.testing.assert_allclose(steps[-1].end, goal)
    assert steps[-1].phase == "return"
    np.testing.assert_allclose(planner.plan("release", lowered)[-1].end, planner.home_joints)


def test_a_load_lifted_far_out_over_the_bunk_is_drawn_in_to_rise_clear(planner):
    # yard seed 217: a log lifted 6.7 m out, beyond the bunk, left the booms 3 cm over a stake,
    # below the 0.1 m margin, where the crane cannot rise: the transfer, the look and the return
    # home were all refused, and the job ended with the log in the tongs
    lifted = planner.grasp(planner.home_joints, (3.58, -5.72, 0.10), 0.06)[-1].end
    assert not planner.loaded.is_valid(lifted)
    start = planner.centre(lifted)
    for steps in (planner.unload(lifted), planner.plan("look", lifted, yaw=-1.2), planner.home(lifted)):
        path = steps[0].path
        clear = next(k for k, q in enumerate(path.waypoints) if planner.loaded.is_valid(q))
        risen = planner.centre(path.waypoints[clear])
        # drawn in towards the slew axis, a little, and up; nothing touched on the way
        assert 0 < math.hypot(*(risen[:2] - start[:2])) <= 2.0 + 1e-6
        assert math.hypot(risen[0] - desc.DH_TABLE[0].a, risen[1]) < math.hypot(start[0] - desc.DH_TABLE[0].a, start[1])
        assert risen[2] > start[2]
        assert min(planner.loaded.distances(q).min() for q in dense(path)) > 0.0
