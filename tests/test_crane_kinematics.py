"""The crane description, its URDF, and the two forward models (pinocchio vs direct DH)."""
import math

import numpy as np
import pytest

from crane import description as desc
from crane.kinematics import (CraneModel, UnreachableError, dh_forward, grapple_yaw, plumb_grasp_centre,
                              solve_grasp_ik, solve_ik, wrap_angle)
from crane.urdf import URDF_PATH, build_urdf


@pytest.fixture(scope="module")
def model():
    return CraneModel()


def random_joints(rng):
    joints = {n: rng.uniform(*desc.JOINT_LIMITS[n]) for n in desc.ACTUATED_JOINTS}
    joints.update({n: rng.uniform(-desc.PASSIVE_LIMIT, desc.PASSIVE_LIMIT)
                   for n in desc.PASSIVE_JOINTS})
    return joints


def test_committed_urdf_is_current():
    assert URDF_PATH.read_text() == build_urdf(), "run `python -m crane.urdf` and commit crane.urdf"


def test_dh_table_checks_from_field_notes():
    frames = dh_forward({})
    np.testing.assert_allclose(frames[3][:3, 3], (5.149, 0, 1.364), atol=1e-12)
    np.testing.assert_allclose(frames[6][:3, 3], (5.149, 0, 0.747), atol=1e-12)
    np.testing.assert_allclose(dh_forward({"telescope": 1.8})[3][:3, 3], (6.949, 0, 1.364),
                               atol=1e-12)


def test_pinocchio_fk_equals_direct_dh_over_1000_configurations(model):
    rng = np.random.default_rng(7)
    links = tuple(f"{row.joint}_link" for row in desc.DH_TABLE)
    worst = 0.0
    for _ in range(1000):
        joints = random_joints(rng)
        poses = model.frame_poses(joints, links)
        for frame, link in zip(dh_forward(joints), links):
            worst = max(worst, float(np.abs(poses[link] - frame).max()))
    assert worst < 1e-9


def test_the_plumb_grasp_centre_without_pinocchio_is_the_models(model):
    rng = np.random.default_rng(11)
    for _ in range(200):
        joints = random_joints(rng)    # the passive joints are ignored: the grapple taken plumb
        assert plumb_grasp_centre(joints) == pytest.approx(model.grapple_centre(joints), abs=1e-9)


def test_pybullet_loads_the_urdf_with_the_same_kinematics():
    import pybullet as p
    client = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(str(URDF_PATH), useFixedBase=True, physicsClientId=client)
        index = {p.getJointInfo(body, i, physicsClientId=client)[1].decode(): i
                 for i in range(p.getNumJoints(body, physicsClientId=client))}
        for name in desc.ALL_JOINTS:
            assert name in index
        joints = random_joints(np.random.default_rng(3))
        for name, value in joints.items():
            p.resetJointState(body, index[name], value, physicsClientId=client)
        rotator = p.getLinkState(body, index["rotator"], computeForwardKinematics=True,
                                 physicsClientId=client)
        np.testing.assert_allclose(rotator[4], dh_forward(joints)[6][:3, 3], atol=1e-6)
    finally:
        p.disconnect(client)


def test_horizontal_reach_is_about_seven_metres():
    tip = dh_forward({"telescope": 1.8, "outer_boom": 0.0, "main_boom": 0.0})[3][:3, 3]
    reach = tip[0] - desc.DH_TABLE[0].a
    assert 6.9 < reach < 7.2


def test_ik_round_trip_hits_target_plumb_within_limits():
    rng = np.random.default_rng(11)
    solved = 0
    for _ in range(300):
        radius, bearing = rng.uniform(2.5, 6.5), rng.uniform(-1.5, 1.5)
        target = (radius * math.cos(bearing), radius * math.sin(bearing), rng.uniform(0.2, 2.5))
        yaw = rng.uniform(-math.pi, math.pi)
        try:
            solution = solve_ik(target, yaw)
        except UnreachableError:
            continue
        solved += 1
        for name, value in solution.actuated().items():
            lo, hi = desc.JOINT_LIMITS[name]
            assert lo <= value <= hi, name
        frame7 = dh_forward(solution.joints)[6]
        np.testing.assert_allclose(frame7[:3, 3], target, atol=1e-9)
        assert frame7[2, 2] == pytest.approx(-1.0, abs=1e-9)     # z7 along gravity
        assert math.cos(2 * (grapple_yaw(solution.joints) - yaw)) == pytest.approx(1.0, abs=1e-9)
        np.testing.assert_allclose(frame7[:3, 0][:2], [math.cos(grapple_yaw(solution.joints)),
                                                      math.sin(grapple_yaw(solution.joints))],
                                   atol=1e-9)
    assert solved > 250


def test_grasp_ik_puts_grasp_centre_on_the_point_and_tongs_off_the_ground(model):
    solution = solve_grasp_ik((4.5, 0.8, 0.6), 0.4)
    np.testing.assert_allclose(model.grapple_centre(solution.joints), (4.5, 0.8, 0.6), atol=1e-9)
    low = solve_grasp_ik((4.5, 0.8, 0.05), 0.4)
    rotator_z = model.frame_pose(low.joints, "rotator_link")[2, 3]
    assert rotator_z == pytest.approx(desc.GRAPPLE.sweep_depth + 0.01)


@pytest.mark.parametrize("target, reason", [
    ((9.0, 0.0, 0.5), "beyond"),
    ((-3.0, 0.2, 0.5), "slew"),
    ((-0.06, 0.0, 0.5), "slew axis"),
    ((4.0, 0.0, float("nan")), "not finite"),
])
def test_unreachable_targets_say_why(target, reason):
    with pytest.raises(UnreachableError, match=reason):
        solve_ik(target, 0.0)


def test_rotator_hint_picks_the_nearer_of_two_equivalent_angles():
    a = solve_ik((4.0, 0.5, 0.5), 0.3, rotator_hint=1.0).joints["rotator"]
    b = solve_ik((4.0, 0.5, 0.5), 0.3, rotator_hint=-2.0).joints["rotator"]
    assert abs(wrap_angle(a - b)) == pytest.approx(math.pi)
    assert abs(wrap_angle(a - 1.0)) <= math.pi / 2 and abs(wrap_angle(b + 2.0)) <= math.pi / 2


def test_camera_turns_with_slew_and_looks_forward_down(model):
    for slew in (-1.0, 0.0, 0.7):
        pose = model.camera_pose({"slew": slew, "main_boom": 0.9, "telescope": 1.0})
        forward = pose[:3, 2]
        assert forward[2] < -0.5                      # looks down
        heading = math.atan2(forward[1], forward[0])
        assert abs(wrap_angle(heading - slew)) < 0.3  # and ahead of the boom
        np.testing.assert_allclose(pose, model.camera_pose({"slew": slew}), atol=1e-12)
    fx, fy, cx, cy = desc.ZED2I.intrinsics()
    assert 2 * math.degrees(math.atan(desc.ZED2I.width / 2 / fx)) == pytest.approx(110.0)
    assert (cx, cy) == (639.5, 359.5)


def test_grapple_opening_range_matches_the_thesis():
    lo, hi = desc.GRAPPLE.tong_limits
    assert desc.GRAPPLE.opening_cm(lo) == pytest.approx(-72.8, abs=0.01)
    assert desc.GRAPPLE.opening_cm(hi) == pytest.approx(146.2, abs=0.01)


def test_tong_fingers_interleave_over_a_wide_jaw():
    g = desc.GRAPPLE
    left, right = g.finger_offsets
    sides = sorted([(x, "L") for x in left] + [(x, "R") for x in right])   # x along the hinge axis
    assert [s for _, s in sides] in (["L", "R", "L", "R"], ["R", "L", "R", "L"])
    span = sides[-1][0] - sides[0][0] + g.tong_width
    assert span > 0.7, "a log held off its centre pitches out of a narrow jaw"


def test_rotator_hint_counts_travel_inside_the_joint_range_not_around_the_circle():
    # Over the bunk (slew about -1.39) the two rotator angles are about 0.18 and -2.96. From 1.82,
    # -2.96 is 1.50 rad away around the circle but 4.78 rad of travel: the rotator does not wrap.
    q = solve_ik((0.6, -3.6, 3.4), 0.0, rotator_hint=1.82).joints
    assert abs(q["rotator"] - 1.82) < math.pi / 2 + 0.1
    assert q["rotator"] == pytest.approx(wrap_angle(q["slew"] + math.pi / 2), abs=1e-9)
