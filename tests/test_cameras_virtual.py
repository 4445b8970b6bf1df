import math

import numpy as np
import pytest

from cameras import (Cylinders, PinholeCamera, d435_depth, look_down_pose, quaternion_from_rotation,
                     render_depth, rotation_from_quaternion, rotation_from_rpy, rpy_from_rotation, zed2i)
from cameras import virtual


def centre_pixel(depth):
    """Depth at the principal point (odd sizes put it on a pixel centre)."""
    h, w = depth.shape
    assert h % 2 and w % 2
    return depth[h // 2, w // 2]


def test_nadir_depth_to_top_of_horizontal_log():
    cam = d435_depth(301, 301)
    pos, rot = look_down_pose([4.0, 1.0, 0.0], 3.5, yaw=0.7)
    log = Cylinders.from_rpy([[4.0, 1.0, 0.2]], [[0.3, 0.0, 1.1]], [3.0], [0.4])
    depth = render_depth(cam, pos, rot, log)
    assert centre_pixel(depth) == pytest.approx(3.5 - 0.4, abs=1e-5)


def test_nadir_depth_to_cap_of_standing_log():
    cam = d435_depth(301, 301)
    pos, rot = look_down_pose([0.0, 0.0, 0.0], 4.0)
    log = Cylinders.from_rpy([[0.0, 0.0, 1.0]], [[0.0, -math.pi / 2, 0.0]], [2.0], [0.3])
    assert centre_pixel(render_depth(cam, pos, rot, log)) == pytest.approx(4.0 - 2.0, abs=1e-4)


def test_ground_plane_planar_depth_and_background():
    cam = d435_depth(64, 48)
    pos, rot = look_down_pose([1.0, 2.0, 0.0], 3.0, yaw=-0.4)
    assert np.allclose(render_depth(cam, pos, rot, None, ground=True), 3.0, atol=1e-5)
    empty = render_depth(cam, pos, rot, None, ground=False, background=-1.0)
    assert np.all(empty == -1.0)
    assert np.all(np.isnan(render_depth(cam, pos, rot, None, ground=False)))
    # looking up, the ground is never seen
    up = np.diag([1.0, -1.0, -1.0]) @ rot
    assert np.all(np.isnan(render_depth(cam, pos, up, None, ground=True)))


def random_pile(rng, n, centre=(5.0, 0.0)):
    return Cylinders.from_rpy(
        np.c_[centre[0] + rng.uniform(-1, 1, n), centre[1] + rng.uniform(-1, 1, n), rng.uniform(0.1, 0.6, n)],
        np.c_[rng.uniform(-1, 1, n), rng.uniform(-0.4, 0.4, n), rng.uniform(-3, 3, n)],
        rng.uniform(1.0, 4.0, n), rng.uniform(0.1, 0.45, n))


def test_footprint_culling_matches_evaluating_every_pixel():
    rng = np.random.default_rng(3)
    cam = d435_depth(120, 100)
    for trial in range(5):
        logs = random_pile(rng, 8)
        pos, rot = look_down_pose([5.0, 0.0, 0.0], rng.uniform(2.5, 5.0), rng.uniform(-3, 3))
        rot = rotation_from_rpy(*rng.uniform(-0.3, 0.3, 3)) @ rot   # oblique views too
        fast = render_depth(cam, pos, rot, logs, ground=False, background=np.inf)
        x, y, d2 = virtual._rays(cam)
        centres, axes = (logs.centres - pos) @ rot, logs.axes @ rot
        full = np.min([virtual._intersect(x, y, d2, centres[i], axes[i], logs.lengths[i] / 2,
                                          logs.diameters[i] / 2) for i in range(len(logs))], axis=0)
        np.testing.assert_allclose(fast.ravel(), full.astype(np.float32), rtol=1e-5)


def test_rendered_points_lie_on_the_surfaces_they_are_labelled_with():
    rng = np.random.default_rng(7)
    cam = d435_depth(150, 150)
    logs = random_pile(rng, 12)
    pos, rot = look_down_pose([5.0, 0.0, 0.0], 4.0, 0.5)
    depth, labels = render_depth(cam, pos, rot, logs, return_labels=True)
    u, v = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
    points = cam.deproject(u, v, depth) @ rot.T + pos          # optical -> base
    assert np.allclose(points[labels == -1][:, 2], 0.0, atol=1e-4)  # everything else is ground
    assert (labels >= 0).sum() > 1000
    for i in range(len(logs)):
        rel = points[labels == i] - logs.centres[i]
        axial = rel @ logs.axes[i]
        radial = np.linalg.norm(rel - axial[:, None] * logs.axes[i], axis=1)
        r, h = logs.diameters[i] / 2, logs.lengths[i] / 2
        on_side = np.isclose(radial, r, atol=2e-3) & (np.abs(axial) <= h + 2e-3)
        on_cap = np.isclose(np.abs(axial), h, atol=2e-3) & (radial <= r + 2e-3)
        assert np.all(on_side | on_cap), f"log {i}"


def test_nearest_log_wins():
    cam = d435_depth(101, 101)
    pos, rot = look_down_pose([0.0, 0.0, 0.0], 3.0)
    low = [0.0, 0.0, 0.15]
    high = [0.0, 0.0, 0.15 + 0.3 / 2 + 0.2 / 2]      # resting on the lower, crossed
    logs = Cylinders.from_rpy([low, high], [[0, 0, 0], [0, 0, math.pi / 2]], [2.0, 2.0], [0.3, 0.2])
    depth, labels = render_depth(cam, pos, rot, logs, return_labels=True)
    assert labels[50, 50] == 1
    assert centre_pixel(depth) == pytest.approx(3.0 - (0.3 + 0.2), abs=1e-5)


def test_look_down_pose_image_axes():
    cam = d435_depth()
    for yaw in (0.0, math.pi / 2, -2.0):
        pos, rot = look_down_pose([2.0, 3.0, 0.0], 3.0, yaw)
        ahead = np.array([2.0 + math.cos(yaw), 3.0 + math.sin(yaw), 0.0])   # 1 m along yaw
        uv = cam.project((ahead - pos) @ rot)[0]
        assert uv[0] > cam.cx + 50 and abs(uv[1] - cam.cy) < 1e-6
        assert np.allclose(rot.T @ rot, np.eye(3)) and np.isclose(np.linalg.det(rot), 1.0)


def test_pinhole_roundtrips_and_presets():
    cam = d435_depth()
    assert cam.hfov_deg == pytest.approx(87.0)
    assert cam.width == cam.height == 300
    assert zed2i().hfov_deg == pytest.approx(110.0) and zed2i().width == 1280
    assert PinholeCamera.from_k(cam.width, cam.height, cam.k) == cam
    pts = np.array([[0.3, -0.2, 2.0], [-1.0, 0.5, 4.0]])
    uv = cam.project(pts)
    assert np.allclose(cam.deproject(uv[:, 0], uv[:, 1], pts[:, 2]), pts)
    info = cam.camera_info_fields()
    assert info["k"][0] == cam.fx and info["p"][2] == cam.cx


def test_rotation_helpers():
    rng = np.random.default_rng(0)
    for _ in range(20):
        rpy = rng.uniform([-3, -1.5, -3], [3, 1.5, 3])
        rot = rotation_from_rpy(*rpy)
        assert np.allclose(rotation_from_rpy(*rpy_from_rotation(rot)), rot)
        assert np.allclose(rotation_from_quaternion(*quaternion_from_rotation(rot)), rot)
    # eq. 3.2: yaw alone turns the log's x axis in the ground plane
    assert np.allclose(rotation_from_rpy(0, 0, math.pi / 2)[:, 0], [0, 1, 0], atol=1e-12)
    with pytest.raises(ValueError):
        rotation_from_quaternion(0, 0, 0, 0)
    with pytest.raises(ValueError):
        Cylinders.from_rpy([[0, 0, 0]], [[0, 0, 0]], [0.0], [0.2])
