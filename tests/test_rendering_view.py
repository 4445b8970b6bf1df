"""Virtual rendering (3.3, 4.5): shortened cylinders, cuboid, camera yaw, Algorithm 1, messages."""
import math

import numpy as np
import pytest

from cameras import Cylinders, d435_depth, look_down_pose, render_depth, rotation_from_quaternion
from schemas import codec
from services.rendering.messages import render_messages
from services.rendering.settings import Settings
from services.rendering.virtual_view import (bounding_cuboid, dominant_yaw, edges_outside, logs_from_cluster,
                                             place_camera, render_views, view_yaws, virtual_logs)


def pile(specs):
    """specs: (x, y, z, yaw, length, diameter[, pitch])."""
    centres = [s[:3] for s in specs]
    rpy = [(0.0, s[6] if len(s) > 6 else 0.0, s[3]) for s in specs]
    return Cylinders.from_rpy(centres, rpy, [s[4] for s in specs], [s[5] for s in specs])


def cluster_message(specs, cluster_id=3):
    Log = codec.msgtype("loader_msgs/msg/Log")
    logs = [Log(id=i, pose=codec.pose(s[:3], (0, 0, 0, 1)), roll=0.0, pitch=s[6] if len(s) > 6 else 0.0,
                yaw=s[3], length=s[4], diameter=s[5], confidence=0.9, visible_fraction=1.0)
            for i, s in enumerate(specs)]
    centre = np.mean([s[:3] for s in specs], axis=0)
    return codec.msgtype("loader_msgs/msg/LogCluster")(
        id=cluster_id, centre=codec.msgtype("geometry_msgs/msg/Point")(x=centre[0], y=centre[1], z=centre[2]),
        distance_to_base=float(np.linalg.norm(centre)), logs=logs)


def test_logs_are_shortened_by_grapple_width_and_ten_percent():
    logs = virtual_logs([[0, 0, 0.1], [1, 0, 0.1]], [[0, 0, 0], [0, 0, 0]], [3.0, 0.3], [0.2, 0.2],
                        grapple_width=0.22, margin_fraction=0.10, min_length=0.2)
    assert logs.lengths[0] == pytest.approx(3.0 * 0.9 - 0.22)
    assert logs.lengths[1] == pytest.approx(0.2)       # never below min_length


def test_cuboid_is_the_box_of_the_log_ends():
    logs = pile([(4.0, 0.0, 0.3, 0.0, 2.0, 0.2, -math.asin(0.2)), (4.0, 1.0, 0.1, math.pi / 2, 1.0, 0.2)])
    lo, hi = bounding_cuboid(logs)
    assert lo == pytest.approx([4.0 - math.sqrt(1 - 0.04), 0.0, 0.1])
    assert hi == pytest.approx([4.0 + math.sqrt(1 - 0.04), 1.5, 0.5])


def test_dominant_yaw_is_modulo_pi_and_length_weighted():
    assert abs(math.sin(dominant_yaw(pile([(0, 0, 0.1, 3.1, 2, 0.2), (0, 1, 0.1, -3.1, 2, 0.2)])))) < 1e-9
    yaw = dominant_yaw(pile([(0, 0, 0.1, 0.2, 3.0, 0.2), (0, 1, 0.1, 1.2, 1.0, 0.2)]))
    assert 0.2 < yaw < 0.7


def image_angle_of_log(depth):
    """Orientation of the near pixels (the log) counter-clockwise from image right, image y up."""
    v, u = np.nonzero(depth < np.nanmax(depth) - 0.05)
    pts = np.c_[u - u.mean(), -(v - v.mean())]
    _, _, vt = np.linalg.svd(pts, full_matrices=False)
    return math.atan2(vt[0][1], vt[0][0]) % math.pi


def test_camera_yaw_puts_the_log_at_079_rad_in_the_image():
    logs = virtual_logs([[4.0, 1.0, 0.12]], [[0, 0, 1.3]], [2.5], [0.24], 0.22, 0.1, 0.2)
    view = render_views(logs, Settings())[0]
    assert view.yaw == pytest.approx(1.3 - 0.79)
    assert image_angle_of_log(view.depth) == pytest.approx(0.79, abs=0.03)
    off = render_views(logs, Settings(align_yaw=False))[0]
    assert off.yaw == 0.0 and image_angle_of_log(off.depth) == pytest.approx(1.3, abs=0.03)


def test_single_log_view_is_three_metres_above_and_sees_the_log_top():
    logs = virtual_logs([[4.0, 1.0, 0.12]], [[0, 0, 0.4]], [2.0], [0.24], 0.22, 0.1, 0.2)
    view = render_views(logs, Settings())[0]
    assert view.height == pytest.approx(3.0) and view.contained and view.renders == 1
    assert view.position == pytest.approx([4.0, 1.0, 3.12])
    assert view.depth[150, 150] == pytest.approx(3.0 - 0.12, abs=0.01)   # top of the log
    assert view.depth[5, 5] == pytest.approx(3.12, abs=1e-4)             # the ground


def random_pile(rng, n):
    xy = rng.uniform(-1.5, 1.5, (n, 2)) * rng.uniform(0.3, 2.0)
    centres = np.c_[xy + [4.0, 0.0], rng.uniform(0.08, 0.5, n)]
    rpy = np.c_[np.zeros(n), rng.uniform(-0.15, 0.15, n), rng.uniform(-math.pi, math.pi, n)]
    return virtual_logs(centres, rpy, rng.uniform(1.5, 3.5, n), rng.uniform(0.15, 0.3, n), 0.22, 0.1, 0.2)


def test_algorithm1_shortcut_gives_the_same_height_as_the_plain_loop():
    rng = np.random.default_rng(7)
    s = Settings()
    raised = 0
    for _ in range(12):
        logs = random_pile(rng, int(rng.integers(1, 8)))
        yaw = float(rng.uniform(-math.pi, math.pi))
        fast, plain = place_camera(logs, yaw, s), place_camera(logs, yaw, s, shortcut=False)
        assert fast.height == pytest.approx(plain.height) and fast.renders <= plain.renders
        assert np.array_equal(fast.depth, plain.depth, equal_nan=True)
        raised += fast.height > s.start_height + 1e-9
        if fast.contained and fast.height > s.start_height + 1e-9:
            # minimal: 10 cm lower an edge is still outside the inner box
            lower = place_camera(logs, yaw, Settings(start_height=fast.height - s.step,
                                                     max_height=fast.height - s.step), shortcut=False)
            assert edges_outside(lower.depth, s.inner_box, s.canny_low, s.canny_high)
        if fast.contained:
            assert not edges_outside(fast.depth, s.inner_box, s.canny_low, s.canny_high)
    assert raised >= 3   # the random piles did exercise the raising


def thesis_algorithm1_height(logs, yaw, s):
    """Algorithm 1 exactly as printed: Canny edges only, raise 10 cm until none is outside."""
    lo, hi = bounding_cuboid(logs)
    centre = (lo + hi) / 2
    camera = d435_depth(s.image_size, s.image_size)
    height = s.start_height
    while True:
        position, rotation = look_down_pose(centre, height, yaw)
        depth = render_depth(camera, position, rotation, logs)
        if not edges_outside(depth, s.inner_box, s.canny_low, s.canny_high) or height >= s.max_height - 1e-9:
            return height
        height += s.step


def test_end_point_condition_changes_algorithm1_by_at_most_one_step():
    rng = np.random.default_rng(11)
    s = Settings()
    steps = []
    for _ in range(30):
        logs = random_pile(rng, int(rng.integers(1, 10)))
        yaw = float(rng.uniform(-math.pi, math.pi))
        steps.append(round((place_camera(logs, yaw, s).height - thesis_algorithm1_height(logs, yaw, s)) / s.step))
    assert set(steps) <= {0, 1} and steps.count(0) >= 25


def test_a_log_outside_the_first_view_still_raises_the_camera():
    # Canny alone sees nothing at 3 m (both logs out of the image) and would stop there
    logs = virtual_logs([[0, -3.5, 0.1], [0, 3.5, 0.1]], [[0, 0, 0], [0, 0, 0]], [2, 2], [0.2, 0.2], 0.22, 0.1, 0.2)
    assert thesis_algorithm1_height(logs, 0.0, Settings()) == pytest.approx(3.0)
    view = place_camera(logs, 0.0, Settings())
    assert view.contained and view.height > 5.0
    assert np.sum(view.depth < view.depth.max() - 0.1) > 100     # both logs are in the image


def test_wide_pile_stops_at_the_upper_bound():
    logs = virtual_logs([[0, -6, 0.1], [0, 6, 0.1]], [[0, 0, 0], [0, 0, 0]], [2, 2], [0.2, 0.2], 0.22, 0.1, 0.2)
    view = place_camera(logs, 0.0, Settings(max_height=4.0))
    assert not view.contained and view.height == pytest.approx(4.0)


def test_messages_carry_pose_intrinsics_and_view_numbering():
    specs = [(4.0, 0.5, 0.12, 0.5, 2.4, 0.24), (4.1, 0.75, 0.13, 0.52, 2.8, 0.26)]
    s = Settings(view_yaw_offsets=[0.0, -0.12, 0.09])
    msgs = render_messages(cluster_message(specs), s, 0.22, 12.5, request_id=41)
    assert [m.view_index for m in msgs] == [0, 1, 2] and {m.view_count for m in msgs} == {3}
    assert {m.request_id for m in msgs} == {41} and {m.cluster_id for m in msgs} == {3}
    yaws = view_yaws(logs_from_cluster(cluster_message(specs), s, 0.22), s)
    for msg, yaw in zip(msgs, yaws):
        msg = codec.decode(codec.encode(msg), "loader_msgs/msg/VirtualDepth")
        depth = codec.array_from_image(msg.depth)
        assert depth.shape == (300, 300) and msg.depth.encoding == "32FC1"
        assert msg.info.k[0] == pytest.approx(150 / math.tan(math.radians(87 / 2)))
        q = msg.camera_pose.orientation
        rot = rotation_from_quaternion(q.x, q.y, q.z, q.w)
        assert rot[:, 2] == pytest.approx([0, 0, -1], abs=1e-9)               # looking straight down
        assert math.atan2(rot[1, 0], rot[0, 0]) == pytest.approx(yaw, abs=1e-9)  # image right at the yaw
        assert msg.camera_pose.position.z == pytest.approx(0.125 + 3.0, abs=1e-6)   # cuboid centre + 3 m


def test_bad_clusters_are_refused():
    with pytest.raises(ValueError, match="no logs"):
        logs_from_cluster(codec.msgtype("loader_msgs/msg/LogCluster")(
            id=1, centre=codec.msgtype("geometry_msgs/msg/Point")(x=0.0, y=0.0, z=0.0),
            distance_to_base=0.0, logs=[]), Settings(), 0.22)
    bad = cluster_message([(4.0, 0.5, 0.12, float("nan"), 2.4, 0.24)])
    with pytest.raises(ValueError, match="non-finite"):
        logs_from_cluster(bad, Settings(), 0.22)
    with pytest.raises(ValueError):
        Settings(view_yaw_offsets=[])
