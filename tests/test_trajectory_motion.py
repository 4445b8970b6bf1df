"""Trajectory planning: ruckig timing, collision model, OMPL paths, grasp/unload phases, executor."""
from __future__ import annotations

import math

import numpy as np
import pytest

from crane import description as desc
from crane.kinematics import grapple_yaw
from services.trajectory.executor import Executor
from services.trajectory.motions import CLOSE, HOLD, OPEN, MotionPlanner, RefusedError, Step
from services.trajectory.planner import PlanningError, plan_path
from services.trajectory.node import BridgeHolds
from services.trajectory.settings import Settings
from services.trajectory.timing import TimingError, time_path

JOINTS = desc.ACTUATED_JOINTS


@pytest.fixture(scope="module")
def planner():
    return MotionPlanner(Settings())


def joints(q):
    return dict(zip(JOINTS, map(float, q)))


def phase(steps, name):
    """The first step of phase `name` that moves the crane or commands the tongs."""
    return next(s for s in steps if s.phase == name and (s.path is not None or s.grapple is not None))


def dense(path, dt=0.02):
    times = np.arange(0.0, path.duration, dt)
    return times, [path.sample(t) for t in times]


# --- timing


def test_timed_path_respects_limits_and_stops_on_waypoints(planner):
    limits = planner.limits
    waypoints = np.array([[0.0, 0.5, -1.0, 0.5, 0.0], [0.8, 1.0, -0.5, 1.2, 2.0],
                          [-0.5, 0.2, -2.0, 0.3, -1.0]])
    path = time_path(waypoints, limits)
    _, samples = dense(path)
    pos = np.array([p for p, _, _ in samples])
    vel = np.array([v for _, v, _ in samples])
    acc = np.array([a for _, _, a in samples])
    assert np.all(np.abs(vel) <= limits.velocity + 1e-6)
    assert np.all(np.abs(acc) <= limits.acceleration + 1e-6)
    assert np.all(pos >= limits.lower - 1e-9) and np.all(pos <= limits.upper + 1e-9)
    for k, start in enumerate(path.starts[:-1]):
        p, v, _ = path.sample(start)
        np.testing.assert_allclose(p, waypoints[k], atol=1e-9)
        np.testing.assert_allclose(v, 0.0, atol=1e-9)
    np.testing.assert_allclose(path.sample(path.duration + 1.0)[0], waypoints[-1])


def test_each_segment_stays_on_the_joint_space_line(planner):
    a, b = np.array([0.0, 0.5, -1.0, 0.5, 0.0]), np.array([0.8, 1.0, -0.5, 1.2, 2.0])
    path = time_path(np.stack([a, b]), planner.limits)
    for _, (p, _, _) in zip(*dense(path)):
        s = np.dot(p - a, b - a) / np.dot(b - a, b - a)
        np.testing.assert_allclose(p, a + s * (b - a), atol=1e-6)


def test_waypoint_outside_table_4_2_is_refused(planner):
    with pytest.raises(TimingError, match="telescope"):
        time_path(np.array([[0, 0.5, -1.0, 0.5, 0], [0, 0.5, -1.0, 2.5, 0]]), planner.limits)


def test_limits_are_positive_and_complete():
    with pytest.raises(ValueError, match="max_jerk"):
        Settings(max_jerk={"slew": 1.0})
    with pytest.raises(ValueError, match="home"):
        Settings(home={"slew": 0.0, "main_boom": 3.0, "outer_boom": -1.0, "telescope": 0.5, "rotator": 0})
    with pytest.raises(ValueError, match="grasp_opening_cm"):
        Settings(grasp_opening_cm=200.0)
    with pytest.raises(ValueError, match="joint_states_wait_s must be positive, got 0"):
        Settings(joint_states_wait_s=0.0)
    with pytest.raises(ValueError, match=r"lift_limit_scale must be in \(0, 1\], got 0"):
        Settings(lift_limit_scale=0.0)
    with pytest.raises(ValueError, match="tong_speed_rad_s"):
        Settings(tong_speed_rad_s=0.0)
    with pytest.raises(ValueError, match="tip_clearance_m"):
        Settings(tip_clearance_m=(0.05, 0.01))


# --- collision model and OMPL


def test_grapple_inside_the_bunk_is_a_collision(planner):
    b = desc.BUNK
    q = planner.ik((b.centre[0], b.centre[1], b.bed_height + 0.3), 0.0, 0.0, "bunk")
    assert not planner.free.is_valid(q)
    assert any("bunk" in v for v in planner.free.violations(q))
    assert planner.free.is_valid(planner.home_joints)


def test_planned_transfer_with_a_load_is_collision_free_everywhere(planner):
    grasp = planner.grasp(planner.home_joints, (4.5, 1.5, 0.15), 0.7)
    lifted = grasp[-1].end
    unload = planner.unload(lifted)
    release = planner.release(unload[-1].end)
    for step in unload[:1] + release[-1:]:
        model = planner.loaded if step is unload[0] else planner.free
        _, samples = dense(step.path, 0.05)
        assert all(model.is_valid(p) for p, _, _ in samples)


def test_blocked_line_is_planned_around(planner):
    # Slewing straight across the bunk with the grapple low would hit its stakes.
    b = desc.BUNK
    near = planner.ik((b.centre[0] + 1.7, b.centre[1] - 1.6, 2.0), 0.0, 0.0, "a")
    far = planner.ik((b.centre[0] + 2.5, b.centre[1] + 1.8, 1.8), 0.0, 0.0, "b")
    line = [near + s * (far - near) for s in np.linspace(0, 1, 60)]
    assert not all(planner.loaded.is_valid(q) for q in line)
    path = plan_path(planner.loaded, near, far, time_s=10.0)   # returns once solved; slack for a busy machine
    for a, b2 in zip(path[:-1], path[1:]):
        assert all(planner.loaded.is_valid(a + s * (b2 - a)) for s in np.linspace(0, 1, 40))


def test_goal_in_collision_is_refused_with_the_pair(planner):
    b = desc.BUNK
    inside = planner.ik((b.centre[0], b.centre[1], b.bed_height + 0.3), 0.0, 0.0, "bunk")
    with pytest.raises(PlanningError, match="goal is in collision: .*bunk"):
        plan_path(planner.free, planner.home_joints, inside)


# --- phases


def test_grasp_phases_reach_the_target_with_the_requested_yaw(planner):
    target, yaw = (4.2, -0.8, 0.2), 0.4
    steps = planner.grasp(planner.home_joints, target, yaw)
    assert list(dict.fromkeys(s.phase for s in steps)) == ["above_target", "descend", "close", "creep", "lift"]
    # on the way the tongs close (a known start), open for the grasp opening's time, then hold
    approach = [s for s in steps if s.phase == "above_target"]
    assert [s.grapple for s in approach] == [CLOSE, OPEN, HOLD]
    open_s = desc.GRAPPLE.angle_for_opening(planner.settings.grasp_opening_cm) / planner.settings.tong_speed_rad_s
    assert approach[1].wait_s == pytest.approx(open_s) and 0 < open_s < desc.GRAPPLE.tong_limits[1]
    assert phase(steps, "close").grapple == CLOSE
    at = phase(steps, "descend").end
    sink = planner.settings.grasp_sink_m
    np.testing.assert_allclose(planner.centre(at)[:2], target[:2], atol=1e-6)
    # near the ground the tongs are kept sweeping above it, so the centre may stay higher
    assert planner.centre(at)[2] >= target[2] - sink - 1e-6
    high = (4.2, -0.8, 1.0)   # on top of a pile: exactly a sink below the surface point
    np.testing.assert_allclose(planner.centre(phase(planner.grasp(planner.home_joints, high, yaw), "descend").end),
                               np.subtract(high, (0, 0, sink)), atol=1e-6)
    # yaw is the tong hinge direction (the log direction), modulo pi
    assert abs(math.remainder(grapple_yaw(joints(at)) - yaw, math.pi)) < 1e-6
    above = steps[0].end
    np.testing.assert_allclose(planner.centre(above), np.add(target, (0, 0, planner.settings.approach_height_m)),
                               atol=1e-6)
    assert planner.centre(phase(steps, "lift").end)[2] >= planner.settings.lift_height_m - 1e-6


def test_creep_raises_the_closed_tongs_slowly_before_the_lift():
    slow = MotionPlanner(Settings(creep_m=0.1))
    target, yaw = (4.2, -0.8, 0.2), 0.4
    steps = slow.grasp(slow.home_joints, target, yaw)
    assert list(dict.fromkeys(s.phase for s in steps)) == ["above_target", "descend", "close", "creep", "lift"]
    at, crept = phase(steps, "descend").end, phase(steps, "creep").end
    rise = slow.centre(crept) - slow.centre(at)
    np.testing.assert_allclose(rise, (0, 0, 0.1), atol=1e-6)
    creep = phase(steps, "creep")
    assert creep.grapple is None                 # the close command stays on
    lift = phase(steps, "lift")
    lift_speed = (slow.centre(lift.end)[2] - slow.centre(crept)[2]) / lift.path.duration
    assert 0.1 / creep.path.duration < 0.5 * lift_speed
    with pytest.raises(ValueError, match="creep_m"):
        Settings(creep_m=-0.1)
    with pytest.raises(ValueError, match="creep_limit_scale"):
        Settings(creep_limit_scale=0.0)


def test_the_tongs_press_beside_a_thin_ground_log_before_the_creep():
    planner = MotionPlanner(Settings(press_m=0.02))
    yaw = 0.4
    thin = planner.grasp(planner.home_joints, (4.2, -0.8, 0.10), yaw)   # a 0.10 m log's top
    assert list(dict.fromkeys(s.phase for s in thin)) == ["above_target", "descend", "close", "press", "creep", "lift"]
    at, pressed = phase(thin, "descend").end, phase(thin, "press").end
    np.testing.assert_allclose(planner.centre(pressed) - planner.centre(at), (0, 0, -0.02), atol=1e-6)
    assert phase(thin, "press").grapple is None   # the tongs go on closing
    crept = phase(thin, "creep").end
    np.testing.assert_allclose(planner.centre(crept) - planner.centre(pressed), (0, 0, planner.settings.creep_m),
                               atol=1e-6)
    for top in (0.2, 1.0):   # a thicker log, and a log on a pile: no press
        steps = planner.grasp(planner.home_joints, (4.2, -0.8, top), yaw)
        assert "press" not in {s.phase for s in steps}
    assert "press" not in {s.phase for s in MotionPlanner(Settings(press_m=0.0)).grasp(
        planner.home_joints, (4.2, -0.8, 0.10), yaw)}
    with pytest.raises(ValueError, match="press_m"):
        Settings(press_m=0.5)


@pytest.mark.parametrize("diameter", [0.10, 0.13, 0.20, 0.30])
def test_tong_tips_pass_under_a_ground_log_axis_but_keep_off_the_ground(planner, diameter):
    # a log lying on the ground: its top surface (the grasp point) is one diameter up
    at = phase(planner.grasp(planner.home_joints, (4.0, 0.5, diameter), 0.3), "descend").end
    g, s = desc.GRAPPLE, planner.settings
    tips = planner.centre(at)[2] + g.grasp_depth - g.sweep_depth   # the tips' deepest point
    assert tips >= s.tip_clearance_m[0] - 1e-6, "the tips dig into the ground"
    assert tips < diameter / 2 - 0.01, "the tips pass over the log's axis and push it away"
    if diameter / 2 - s.tip_below_axis_m > s.tip_clearance_m[1]:
        assert tips > s.tip_clearance_m[1] - 1e-6, "a thick log lets the tips keep well off the ground"


def test_vertical_moves_stay_on_the_vertical_line(planner):
    target = (5.0, 1.0, 0.15)
    steps = planner.grasp(planner.home_joints, target, -1.0)
    tol = planner.settings.straight_line_tolerance_m
    for step in (phase(steps, "descend"), phase(steps, "lift")):
        _, samples = dense(step.path, 0.05)
        xy = np.array([planner.centre(p)[:2] for p, _, _ in samples])
        assert np.max(np.linalg.norm(xy - np.array(target[:2]), axis=1)) < 2.5 * tol


def test_unload_lowers_over_the_bunk_yaw_and_the_release_ends_home(planner):
    steps = planner.unload(planner.grasp(planner.home_joints, (4.0, 0.0, 0.15), 0.0)[-1].end)
    assert [s.phase for s in steps] == ["transfer", "lower"]
    drop = steps[1].end
    b = desc.BUNK
    np.testing.assert_allclose(planner.centre(drop)[:2], b.centre, atol=1e-6)
    assert abs(math.remainder(grapple_yaw(joints(drop)) - planner.settings.bunk_yaw, math.pi)) < 1e-6
    release = planner.release(drop)
    assert [s.phase for s in release] == ["open", "return", "return"]
    np.testing.assert_allclose(release[-1].end, planner.home_joints)


def test_an_unload_points_the_hinge_axis_the_way_asked_not_modulo_pi(planner):
    """The coordinator places a load held off its centre by which way the tongs point."""
    lifted = planner.grasp(planner.home_joints, (4.0, 0.0, 0.15), 0.0)[-1].end
    b = desc.BUNK
    for yaw in (0.0, math.pi, -math.pi / 2 + 0.3):
        drop = planner.unload(lifted, (b.centre[0], b.centre[1], b.bed_height + 1.5), yaw)[-1].end
        assert abs(math.remainder(grapple_yaw(joints(drop)) - yaw, 2 * math.pi)) < 1e-6, yaw


def test_a_load_held_over_the_bunk_is_moved_along_it_and_lowered_without_rising_again(planner):
    """The coordinator looks where a pair hangs over the bunk, then asks for the drop point moved."""
    lifted = planner.grasp(planner.home_joints, (4.0, 0.0, 0.15), 0.0)[-1].end
    b = desc.BUNK
    staged = planner.unload(lifted, (b.centre[0], b.centre[1], b.bed_height + 1.5), 0.0)[-1].end
    point = (b.centre[0] + 0.4, b.centre[1], b.bed_height + 0.9)
    steps = planner.unload(staged, point, 0.0)
    assert [s.phase for s in steps] == ["lower"]
    heights = [planner.centre(q)[2] for q in steps[0].path.waypoints]
    assert max(heights) <= b.bed_height + 1.5 + 1e-6            # no rise to the transfer height
    np.testing.assert_allclose(planner.centre(steps[0].end), point, atol=1e-3)
    # asked again for the point it holds the load at (a retried request): lowered in place
    again = planner.unload(staged, (b.centre[0], b.centre[1], b.bed_height + 1.5), 0.0)
    assert [s.phase for s in again] == ["lower"] and again[0].path.duration < 0.5
    # below the point asked (or off the bed) it is a transfer as before
    assert [s.phase for s in planner.unload(steps[0].end, (b.centre[0], b.centre[1], b.bed_height + 1.5), 0.0)] == [
        "transfer", "lower"]


@pytest.mark.parametrize("target, reason", [
    ((9.0, 0.0, 0.2), "beyond"),
    ((-3.0, -0.5, 0.2), "slew"),
    ((0.2, 0.0, 0.2), "too close|inside Table 4.2"),
    ((float("nan"), 0.0, 0.2), "not finite"),
])
def test_unreachable_targets_are_refused_with_the_reason(planner, target, reason):
    with pytest.raises(RefusedError, match=reason):
        planner.grasp(planner.home_joints, target, 0.0)


def test_unknown_action_is_refused(planner):
    with pytest.raises(RefusedError, match="unknown action"):
        planner.plan("dance", planner.home_joints)


def test_start_near_the_ground_rises_before_planning(planner):
    at = phase(planner.grasp(planner.home_joints, (4.0, 0.5, 0.15), 0.3), "descend").end
    assert not planner.free.is_valid(at)
    steps = planner.home(at)
    centres = np.array([planner.centre(q) for q in steps[0].path.waypoints])
    risen = np.flatnonzero(centres[:, 2] >= planner.settings.lift_height_m - 1e-6)[0]
    np.testing.assert_allclose(centres[:risen + 1, :2], np.tile(centres[0, :2], (risen + 1, 1)), atol=0.05)
    np.testing.assert_allclose(steps[0].end, planner.home_joints)


# --- executor


def test_executor_runs_phases_in_order_and_tracks(planner):
    steps = planner.grasp(planner.home_joints, (4.0, 0.5, 0.15), 0.3)
    ex = Executor(steps, 0.0, planner.home_joints, 0.05, 5.0)
    phases, grapple, t = [], [], 0.0
    while True:
        tick = ex.tick(t, None if t == 0 else last)
        phases += tick.phases
        grapple += tick.grapple
        last = tick.position   # a perfect follower
        assert not tick.failure
        if tick.done:
            break
        t += 0.02
        assert t < 200
    assert phases == ["above_target", "descend", "close", "press", "creep", "lift"]
    assert grapple == [CLOSE, OPEN, HOLD, CLOSE]
    assert t == pytest.approx(ex.total_duration, abs=0.2)
    np.testing.assert_allclose(ex.hold, steps[-1].end)


def test_executor_fails_when_the_crane_does_not_follow(planner):
    steps = planner.home(planner.grasp(planner.home_joints, (4.0, 0.5, 0.15), 0.3)[0].end)
    ex = Executor(steps, 0.0, steps[0].path.waypoints[0], 0.05, 1.0, lag_slow=0.08, lag_stop=0.2)
    stuck = steps[0].path.waypoints[0]
    t, tick, worst = 0.0, None, 0.0
    while t < steps[0].path.duration + 5.0:
        tick = ex.tick(t, stuck)
        worst = max(worst, float(np.max(np.abs(tick.position - stuck))))
        if tick.failure:
            break
        t += 0.02
    # the setpoint runs no further ahead of a crane that does not move than lag_stop
    assert "lags the setpoint" in tick.failure and worst <= 0.2 + 1e-6
    assert t < steps[0].path.duration


def follow_with_the_rotator_twisted(planner, twisted_phases, twist=0.4):
    """Run a grasp on a follower that tracks every joint, but with the rotator `twist` rad off
    its setpoint in `twisted_phases` (a log closed on at an angle); the last tick."""
    steps = planner.grasp(planner.home_joints, (4.0, 0.5, 0.15), 0.3)
    ex = Executor(steps, 0.0, planner.home_joints, 0.05, 1.0, lag_slow=0.08, lag_stop=0.2)
    rotator = JOINTS.index("rotator")
    t, last, tick = 0.0, planner.home_joints, None
    while t < 200:
        tick = ex.tick(t, last)
        if tick.done or tick.failure:
            break
        last = tick.position.copy()
        if ex.phase in twisted_phases:
            last[rotator] += twist
        t += 0.02
    return tick


def test_the_load_may_turn_the_rotator_while_the_tongs_close_on_it_and_lift_it(planner):
    # yard seed 1045: "creep: joints did not reach the setpoint within 8.0 s (error 0.062 rotator)"
    # three times, and the grasp was given up
    tick = follow_with_the_rotator_twisted(planner, ("press", "creep", "lift"))
    assert tick.done and not tick.failure
    # anywhere else the rotator off its path is a stall, as any joint
    tick = follow_with_the_rotator_twisted(planner, ("descend",))
    assert "lags the setpoint" in tick.failure and "rotator" in tick.failure
    steps = planner.grasp(planner.home_joints, (4.0, 0.5, 0.15), 0.3)
    assert {s.phase for s in steps if s.yielding} == {"press", "creep", "lift"}


def test_executor_neither_runs_ahead_of_a_held_crane_nor_jumps_after_a_stall(planner):
    steps = planner.grasp(planner.home_joints, (4.0, 0.5, 0.15), 0.3)
    ex = Executor(steps, 0.0, planner.home_joints, 0.05, 5.0, max_advance_s=0.06)
    t, last = 0.0, planner.home_joints
    for _ in range(100):                   # following: 2 s of the path
        last = ex.tick(t, last).position
        t += 0.02
    before = last.copy()
    for _ in range(100):                   # the bridge holds for 2 s: the setpoint stays put
        tick = ex.tick(t, before, holding="stale_setpoint")
        np.testing.assert_allclose(tick.position, before)
        t += 0.02
    t += 1.0                               # a 1 s stall of this process: one small step on
    after = ex.tick(t, before).position
    step_limit = 2 * 0.06 * np.max(planner.limits.velocity)   # one tick's advance, far below 1 s of motion
    assert 0 < np.max(np.abs(after - before)) < step_limit
    assert not ex.tick(t + 0.02, after).failure


def test_executor_fails_when_the_bridge_holds_too_long(planner):
    steps = planner.grasp(planner.home_joints, (4.0, 0.5, 0.15), 0.3)
    ex = Executor(steps, 0.0, planner.home_joints, 0.05, 1.0)
    t, tick = 0.0, None
    while t < 3.0:
        tick = ex.tick(t, planner.home_joints, holding="heartbeat_lost slew")
        if tick.failure:
            break
        t += 0.02
    assert "CAN bridge holds the crane (heartbeat_lost slew)" in tick.failure
    assert t == pytest.approx(1.0, abs=0.05)


def test_executor_wait_only_step():
    step = Step("close", grapple=CLOSE, wait_s=1.0)
    ex = Executor([step], 10.0, np.zeros(5), 0.05, 1.0)
    first = ex.tick(10.0, None)
    assert first.grapple == [CLOSE] and first.phases == ["close"] and not first.done
    ticks = [ex.tick(10.0 + 0.02 * k, None) for k in range(1, 60)]
    assert not any(t.done for t in ticks[:44]) and ticks[-1].done   # 1 s of 20 ms ticks


def test_near_the_base_the_lift_comes_down_to_what_the_crane_reaches(planner):
    # at 2.75 m the boom cannot fold the grasp centre in to 2.2 m up: the lift stops lower, still clear
    steps = planner.grasp(planner.home_joints, (2.75, 0.70, 0.2), 0.3)
    lift = next(s for s in steps if s.phase == "lift")
    top = planner.centre(lift.end)[2]
    assert 0.2 + planner.settings.min_rise_m - 1e-6 <= top < planner.settings.lift_height_m
    with pytest.raises(RefusedError, match="unreachable"):
        planner.grasp(planner.home_joints, (1.0, 0.0, 0.2), 0.3)


def test_a_look_from_far_out_low_rises_only_as_high_as_the_crane_reaches_there(planner):
    """Opened over a pile 7 m out, the crane cannot reach lift height there: it rises as high
    as it can and goes on (a yard run looped on 'rise before look unreachable')."""
    low = planner.ik((6.75, 0.5, 0.1), 0.3, 0.0, "far out")
    assert not planner.free.is_valid(low)        # near the ground: it must rise first
    steps = planner.plan("look", low, yaw=0.0)
    assert steps and steps[-1].end is not None


def test_bridge_holds_follow_each_faults_code_and_subject():
    holds = BridgeHolds()
    holds.update("heartbeat_lost", "slew", True)
    holds.update("heartbeat_lost", "rotator", True)
    holds.update("stale_setpoint", "", True)
    holds.update("setpoint_clamped", "", True)   # not a hold
    assert holds.reason() == "heartbeat_lost rotator, slew, stale_setpoint"
    holds.update("heartbeat_lost", "slew", False)   # one node back, the other still lost
    holds.update("stale_setpoint", "", False)
    assert holds.reason() == "heartbeat_lost rotator"
    holds.update("heartbeat_lost", "rotator", False)
    assert holds.reason() == ""


def test_face_turns_the_hinge_axis_to_the_camera_and_past_it_by_the_requested_turn(planner):
    # the count pose, and a second view of an unsure count 0.35 rad past it (the coordinator's)
    lifted = np.array([0.3, 1.0, -0.5, 0.4, 0.2])
    facing, turned = (phase(planner.plan("face", lifted, yaw=turn), "face").end for turn in (0.0, 0.35))
    gap = grapple_yaw(joints(turned)) - grapple_yaw(joints(facing))
    assert math.remainder(gap - 0.35, math.pi) == pytest.approx(0.0, abs=1e-3)   # tongs are symmetric
    assert np.allclose(facing[:4], turned[:4], atol=1e-3)    # only the rotator turns


def test_a_face_turn_that_is_not_finite_is_refused(planner):
    with pytest.raises(RefusedError, match="face turn is not finite"):
        planner.plan("face", np.array([0.3, 1.0, -0.5, 0.4, 0.2]), yaw=math.nan)
