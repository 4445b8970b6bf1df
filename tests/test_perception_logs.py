"""Perception: logs from depth frames of the crane camera, against the logs the frames were made of.

Frames are rendered with the shared analytic renderer (cameras/) from the camera pose that crane/
forward kinematics gives for a slew angle, so every test knows the truth exactly.
"""
import math

import numpy as np
import pytest

from cameras import Cylinders, render_depth, zed2i
from crane.kinematics import CraneModel
from schemas import codec
from services.perception.camera_pose import JointHistory, camera_pose
from services.perception.cloud import Frame
from services.perception.cylinder import CylinderFit, fit_cylinder, tait_bryan
from services.perception.logs import detect_logs, extended_to_assortment
from services.perception.pipeline import make_mask_source, perceive
from services.perception.settings import Settings

CRANE = CraneModel()
CAMERA = zed2i()


def truth_logs(specs):
    """specs: (x, y, z, yaw, length, diameter[, pitch]) per log."""
    centres = [s[:3] for s in specs]
    rpy = [(0.0, s[6] if len(s) > 6 else 0.0, s[3]) for s in specs]
    return Cylinders.from_rpy(centres, rpy, [s[4] for s in specs], [s[5] for s in specs])


def render_frame(logs, slew=0.0, camera=CAMERA):
    position, rotation = camera_pose(CRANE, slew)
    depth, labels = render_depth(camera, position, rotation, logs, return_labels=True)
    return depth, labels, position, rotation


def detect(logs, settings=Settings(), slew=0.0, depth_edit=None):
    depth, labels, position, rotation = render_frame(logs, slew)
    if depth_edit is not None:
        depth = depth_edit(depth.copy(), labels)
    frame = Frame(None, depth, CAMERA, position, rotation, settings.stride(CAMERA.width))
    return detect_logs(frame, make_mask_source(settings), settings)


def yaw_error(a, b):
    d = (a - b) % math.pi
    return min(d, math.pi - d)


def match(estimates, logs, i):
    """The estimate nearest log i's centre."""
    centre = logs.centres[i]
    return min(estimates, key=lambda e: np.linalg.norm(e.centre - centre))


def assert_close(estimate, logs, i, pos=0.03, yaw_deg=1.5, length=0.08, diameter=0.015):
    yaw = math.atan2(logs.axes[i][1], logs.axes[i][0])
    assert np.linalg.norm(estimate.centre - logs.centres[i]) < pos
    assert math.degrees(yaw_error(estimate.rpy[2], yaw)) < yaw_deg
    assert abs(estimate.length - logs.lengths[i]) < length
    assert abs(estimate.diameter - logs.diameters[i]) < diameter


def test_cylinder_fit_recovers_radius_from_the_upper_half_only():
    rng = np.random.default_rng(3)
    axis = np.array([math.cos(0.4), math.sin(0.4), 0.05])
    axis /= np.linalg.norm(axis)
    b1 = np.cross(axis, [0, 0, 1.0])
    b1 /= np.linalg.norm(b1)
    b2 = np.cross(axis, b1)
    t = rng.uniform(-1.2, 1.2, 3000)
    phi = rng.uniform(0.2, math.pi - 0.2, 3000)   # the upper half, as a camera above sees it
    centre = np.array([4.0, 1.0, 0.14])
    pts = centre + np.outer(t, axis) + 0.14 * (np.outer(np.cos(phi), b1) + np.outer(np.sin(phi), -b2))
    pts += rng.normal(0, 0.002, pts.shape)
    fit = fit_cylinder(pts)
    assert fit.radius == pytest.approx(0.14, abs=0.004)
    assert abs(fit.axis @ axis) > math.cos(math.radians(0.5))
    assert np.linalg.norm(fit.centre - centre) < 0.01
    assert fit.length == pytest.approx(2.4, abs=0.02)
    roll, pitch, yaw = tait_bryan(fit.axis)
    assert yaw == pytest.approx(0.4, abs=0.01) and pitch == pytest.approx(-math.asin(axis[2]), abs=0.01)


def test_single_log():
    logs = truth_logs([(4.5, 0.4, 0.12, 0.6, 2.6, 0.24)])
    found = detect(logs)
    assert len(found) == 1
    assert_close(found[0], logs, 0)
    assert found[0].ends_seen == (True, True) and found[0].confidence > 0.8


def test_touching_parallel_logs_are_split():
    logs = truth_logs([(4.2, -0.5, 0.13, -0.3, 2.8, 0.26), (4.2 + 0.25 * math.sin(0.3), -0.5 + 0.25 * math.cos(0.3),
                                                           0.12, -0.3, 2.4, 0.24)])
    found = detect(logs)
    assert len(found) == 2
    for i in range(2):
        assert_close(match(found, logs, i), logs, i)


def test_crossed_logs_bottom_log_is_joined_across_the_top_one():
    logs = truth_logs([(4.6, 0.3, 0.15, 0.2, 3.0, 0.30), (4.6, 0.3, 0.30 + 0.125, 0.2 + 1.5, 2.5, 0.25)])
    found = detect(logs)
    assert len(found) == 2
    for i in range(2):
        assert_close(match(found, logs, i), logs, i)
    bottom = match(found, logs, 0)
    assert bottom.visible_fraction < 0.98   # the part under the top log was not seen


def test_propped_log_pitch():
    # one end on the ground, the other on a log: pitched up by about 7 degrees
    pitch = -math.asin(0.30 / 2.6)
    logs = truth_logs([(4.8, -0.8, 0.15, 1.2, 3.0, 0.30), (4.0, 0.0, 0.11 + 0.15, 0.0, 2.6, 0.22, pitch)])
    found = detect(logs)
    propped = match(found, logs, 1)
    assert propped.rpy[1] == pytest.approx(pitch, abs=math.radians(1.5))
    assert_close(propped, logs, 1)


def test_partial_view_at_the_image_border_is_reported_with_lower_confidence():
    # a log centred on the left image border, across it
    position, rotation = camera_pose(CRANE, 0.0)
    border = []
    for v in (CAMERA.height * 0.45, CAMERA.height * 0.55):
        ray = rotation @ CAMERA.deproject(0.0, v, 1.0)
        border.append(position + ray * (0.12 - position[2]) / ray[2])
    along = border[1] - border[0]
    yaw = math.atan2(along[1], along[0]) + math.pi / 2
    whole = truth_logs([(border[0][0], border[0][1], 0.12, yaw, 3.0, 0.24)])
    frame_depth, labels, *_ = render_frame(whole)
    assert (labels[:, 0] == 0).sum() > 20   # the log runs out of the frame on the left
    found = detect(whole)
    assert len(found) == 1
    log = found[0]
    assert log.ends_seen.count(False) == 1
    assert log.length < 3.0 - 0.1
    assert log.confidence < 0.8
    assert log.diameter == pytest.approx(0.24, abs=0.015)


def test_a_log_running_out_of_the_frame_goes_on_to_the_assortment_length():
    # as above: the visible part's middle is not the log's; with the yard's shortest log known,
    # the log is lengthened past its hidden end and its middle found again
    position, rotation = camera_pose(CRANE, 0.0)
    ray = rotation @ CAMERA.deproject(0.0, CAMERA.height * 0.5, 1.0)
    edge = position + ray * (0.12 - position[2]) / ray[2]
    yaw = math.atan2(ray[1], ray[0]) + math.pi / 2      # across the left border, half outside
    whole = truth_logs([(edge[0], edge[1], 0.12, yaw, 2.6, 0.24)])
    seen_part = detect(whole)[0]
    lengthened = detect(whole, Settings(min_log_length=2.6))[0]
    truth = whole.centres[0]
    assert np.linalg.norm(seen_part.centre - truth) > 0.4
    assert np.linalg.norm(lengthened.centre - truth) < 0.1
    assert lengthened.length == pytest.approx(2.6)
    assert lengthened.visible_fraction < 0.7 * seen_part.visible_fraction


def test_assortment_length_moves_the_middle_towards_the_hidden_end_only():
    fit = CylinderFit(np.array([1.0, 0.0, 0.1]), np.array([1.0, 0.0, 0.0]), 0.1, -0.5, 0.5, 0.005, 1.0, 400, 1.0)
    same = extended_to_assortment(fit, (True, True), 2.5)       # both ends seen: a short log
    assert same is fit
    assert extended_to_assortment(fit, (True, False), 0.8) is fit   # longer than the assortment
    on = extended_to_assortment(fit, (True, False), 2.5)        # goes on past t_max
    assert on.centre == pytest.approx([1.75, 0.0, 0.1]) and on.length == pytest.approx(2.5)
    assert on.ends[0] == pytest.approx(fit.ends[0])              # the seen end stays
    back = extended_to_assortment(fit, (False, True), 2.5)
    assert back.ends[1] == pytest.approx(fit.ends[1]) and back.centre[0] == pytest.approx(0.25)
    both = extended_to_assortment(fit, (False, False), 2.5)
    assert both.centre == pytest.approx(fit.centre) and both.coverage == pytest.approx(0.4)
    with pytest.raises(ValueError, match="min_log_length"):
        Settings(min_log_length=-1.0)


def test_depth_holes_lower_nothing_but_what_they_hide():
    logs = truth_logs([(4.5, 0.4, 0.12, 0.6, 2.6, 0.24)])

    def holes(depth, labels):
        rows, cols = np.nonzero(labels == 0)
        mid = np.median(cols)
        depth[:, int(mid) - 12:int(mid) + 12] = np.nan      # a stripe without stereo returns
        return depth

    found = detect(logs, depth_edit=holes)
    assert len(found) == 1
    assert_close(found[0], logs, 0)
    assert found[0].visible_fraction < 0.97


def test_empty_ground_gives_no_logs_and_crane_pose_comes_from_slew():
    empty = Cylinders.from_rpy(np.zeros((0, 3)), np.zeros((0, 3)), [], [])
    assert detect(empty) == []
    p0, r0 = camera_pose(CRANE, 0.0)
    p1, r1 = camera_pose(CRANE, 0.5)
    assert not np.allclose(p0, p1) and np.allclose(r0 @ r0.T, np.eye(3))


def rgbd_message(depth, rgb=None, t=1.5):
    h, w = depth.shape
    rgb = np.zeros((h, w, 3), np.uint8) if rgb is None else rgb
    msg = codec.msgtype("loader_msgs/msg/RgbdFrame")(
        header=codec.header(t, "camera_optical_frame"),
        rgb=codec.image_from_array(rgb, "rgb8", t), depth=codec.image_from_array(depth, "32FC1", t),
        info=codec.camera_info(CAMERA.width, CAMERA.height, CAMERA.fx, CAMERA.fy, CAMERA.cx, CAMERA.cy, t))
    return codec.decode(codec.encode(msg), "loader_msgs/msg/RgbdFrame")


def test_message_level_perception_and_bad_frames():
    logs = truth_logs([(4.5, 0.4, 0.12, 0.6, 2.6, 0.24)])
    depth, _, position, rotation = render_frame(logs)
    settings = Settings()
    source = make_mask_source(settings)
    out = perceive(rgbd_message(depth), position, rotation, source, settings)
    assert out.header.frame_id == "base_link" and out.header.stamp.sec == 1
    assert len(out.logs) == 1
    log = out.logs[0]
    assert log.pose.position.x == pytest.approx(4.5, abs=0.03)
    assert log.yaw == pytest.approx(0.6, abs=0.03) and log.roll == 0.0
    # the quaternion is the same rotation as the angles (x axis along the log)
    qx, qy, qz, qw = (log.pose.orientation.x, log.pose.orientation.y, log.pose.orientation.z,
                      log.pose.orientation.w)
    x_axis = np.array([1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy + qz * qw), 2 * (qx * qz - qy * qw)])
    assert x_axis[:2] == pytest.approx([math.cos(0.6), math.sin(0.6)], abs=0.03)
    codec.encode(out)

    bad = rgbd_message(depth)
    bad.info.width = 640
    with pytest.raises(ValueError, match="does not match"):
        perceive(bad, position, rotation, source, settings)


def test_joint_history_interpolates_and_refuses_stale_readings():
    history = JointHistory()
    JointState = codec.msgtype("sensor_msgs/msg/JointState")
    for t, slew in ((1.0, 0.0), (1.1, 0.1)):
        history.add(JointState(header=codec.header(t), name=["main_boom", "slew"],
                               position=np.array([0.3, slew]), velocity=np.zeros(2), effort=np.zeros(0)))
    assert history.slew_at(1.05, 0.5) == pytest.approx(0.05)
    assert history.slew_at(3.0, 0.5) is None
    # a frame processed while readings came in for seconds more still gets its own pose
    for k in range(1, 81):
        history.add(JointState(header=codec.header(1.1 + 0.05 * k), name=["slew"], position=np.array([0.1]),
                               velocity=np.zeros(1), effort=np.zeros(0)))
    assert history.slew_at(1.05, 0.5) == pytest.approx(0.05)
    assert history.joints_near(1.04)["slew"] == 0.0 and history.joints_near(1.07)["slew"] == pytest.approx(0.1)
    # readings older than the horizon before the newest go
    history.add(JointState(header=codec.header(30.0), name=["slew"], position=np.array([0.2]),
                           velocity=np.zeros(1), effort=np.zeros(0)))
    assert history.slew_at(1.05, 0.5) is None and history.joints_near(1.0)["slew"] == pytest.approx(0.2)
    with pytest.raises(ValueError):
        history.add(JointState(header=codec.header(1.2), name=["slew"], position=np.array([np.nan]),
                               velocity=np.zeros(0), effort=np.zeros(0)))


def test_one_piece_over_two_logs_side_by_side_is_split_in_two():
    # a thick and a thin log touching: one mask over both (as when the crease between them is
    # hidden) must still give two logs with their own diameters
    from services.perception.logs import fit_or_split

    r1, r2 = 0.107, 0.052
    gap = 2 * math.sqrt(r1 * r2)
    logs = truth_logs([(4.4, -1.0, r1, 0.1, 2.5, 2 * r1),
                       (4.4 - gap * math.sin(0.1), -1.0 + gap * math.cos(0.1), r2, 0.1, 2.4, 2 * r2)])
    depth, labels, position, rotation = render_frame(logs)
    frame = Frame(None, depth, CAMERA, position, rotation, 2)
    points = frame.points.reshape(-1, 3).astype(float)
    both = np.flatnonzero((labels[::2, ::2].ravel() >= 0) & (points[:, 2] > 0.03))
    parts = fit_or_split(both, points, Settings(), frame)
    assert len(parts) == 2
    diameters = sorted(2 * fit.radius for _, fit in parts)
    assert diameters == pytest.approx([2 * r2, 2 * r1], abs=0.01)
