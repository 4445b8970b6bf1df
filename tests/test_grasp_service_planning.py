import math

import numpy as np
import pytest

from cameras import Cylinders, d435_depth, look_down_pose, quaternion_from_rotation, render_depth, rotation_from_rpy
from models.grasp.inference import ImageGrasp
from models.grasp.metrics import angle_difference
from services.grasp.planning import (ViewAverager, WorldGrasp, average_grasps, check_view, quality_image,
                                     to_world, wrap_half_turn)

CAM = d435_depth(300, 300)


def image_grasp(x, y, angle, quality=0.9):
    return ImageGrasp(float(x), float(y), angle, quality, np.zeros((300, 300)), np.zeros((300, 300)))


def view_of(logs, position, rotation):
    depth = render_depth(CAM, position, rotation, logs)
    return check_view(depth, CAM, position, quaternion_from_rotation(rotation), 300)


@pytest.mark.parametrize("cam_yaw", [0.0, 0.7, -2.5])
def test_centre_pixel_of_a_log_under_a_nadir_camera_is_its_top_and_its_yaw(cam_yaw):
    log_yaw, centre = 1.1, np.array([5.0, -1.0, 0.2])
    logs = Cylinders.from_rpy([centre], [[0, 0, log_yaw]], [3.0], [0.4])
    position, rotation = look_down_pose(centre, 3.5, cam_yaw)
    view = view_of(logs, position, rotation)
    u, v = CAM.project((centre - position) @ rotation)[0]
    g = to_world(image_grasp(u, v, wrap_half_turn(log_yaw - cam_yaw)), view)
    assert g.position == pytest.approx([5.0, -1.0, 0.4], abs=0.01)
    assert angle_difference(g.yaw, log_yaw) < 1e-6
    assert g.image_length == pytest.approx(0.22 * CAM.fx / 3.3, rel=0.01)


def test_oblique_camera_deprojects_onto_the_surface_and_keeps_the_direction():
    logs = Cylinders.from_rpy([[4.0, 1.0, 0.25]], [[0, 0, 0.3]], [4.0], [0.5])
    position, nadir = look_down_pose([4.0, 1.0, 0.0], 4.0, 0.2)
    rotation = rotation_from_rpy(0.15, -0.1, 0.0) @ nadir          # tilted about 10 degrees
    view = view_of(logs, position, rotation)
    # walk along the log's axis on its top line: project two points, aim the image angle between them
    top = np.array([[4.0, 1.0, 0.5], [4.0 + math.cos(0.3), 1.0 + math.sin(0.3), 0.5]])
    uv = CAM.project((top - position) @ rotation)
    angle = math.atan2(-(uv[1, 1] - uv[0, 1]), uv[1, 0] - uv[0, 0])
    g = to_world(image_grasp(uv[0, 0], uv[0, 1], angle), view, depth_window=1)
    assert g.position == pytest.approx(top[0], abs=0.01)
    assert angle_difference(g.yaw, 0.3) < math.radians(3)   # constant-depth direction on a tilted view


def test_bad_views_are_refused_with_reasons():
    position, rotation = look_down_pose([0, 0, 0], 3.0)
    q = quaternion_from_rotation(rotation)
    good = np.full((300, 300), 3.0, np.float32)
    with pytest.raises(ValueError, match="300x300"):
        check_view(np.full((200, 300), 3.0), CAM, position, q, 300)
    with pytest.raises(ValueError, match="no valid pixel"):
        check_view(np.full((300, 300), np.nan), CAM, position, q, 300)
    with pytest.raises(ValueError, match="camera info"):
        check_view(good, d435_depth(640, 480), position, q, 300)
    with pytest.raises(ValueError, match="quaternion"):
        check_view(good, CAM, position, (0, 0, 0, 0), 300)
    with pytest.raises(ValueError, match="not finite"):
        check_view(good, CAM, (np.nan, 0, 3), q, 300)
    holes = good.copy()
    holes[100:200, 100:200] = np.nan
    view = check_view(holes, CAM, position, q, 300)
    with pytest.raises(ValueError, match="no valid depth"):
        to_world(image_grasp(150, 150, 0.0), view)


def world(x, yaw, quality=0.5):
    return WorldGrasp(np.array([x, 0.0, 0.3]), yaw, quality, image_grasp(0, 0, 0), 10.0)


def test_yaw_is_averaged_modulo_pi():
    position, yaw, quality = average_grasps([world(1.0, math.radians(89)), world(2.0, math.radians(-89), 0.7)])
    assert position == pytest.approx([1.5, 0.0, 0.3])
    assert angle_difference(yaw, math.pi / 2) < 1e-9 and quality == pytest.approx(0.6)
    _, yaw, _ = average_grasps([world(0, 0.1), world(0, 0.3), world(0, 0.2 + math.pi)])
    assert yaw == pytest.approx(0.2)
    with pytest.raises(ValueError):
        average_grasps([])


def test_view_averager_waits_for_every_view_and_expires():
    avg = ViewAverager(timeout_s=5.0)
    assert avg.add(7, 1, 0, 1, world(0, 0), now=0.0) is not None       # single view: at once
    assert avg.add(8, 1, 0, 3, world(0, 0), now=0.0) is None
    assert avg.add(8, 1, 2, 3, world(2, 0), now=0.1) is None
    assert avg.add(8, 2, 1, 3, world(9, 0), now=0.1) is None           # another cluster, same id
    done = avg.add(8, 1, 1, 3, world(1, 0), now=0.2)
    assert [g.position[0] for g in done] == [0, 1, 2]
    assert avg.add(9, 1, 0, 2, world(0, 0), now=1.0) is None
    assert avg.add(9, 1, 0, 2, world(5, 0), now=1.5) is None            # a re-render restarts it
    assert avg.expire(now=6.2) == [(8, 2, 1, 3)]
    assert avg.expire(now=7.0) == [(9, 1, 1, 2)]
    with pytest.raises(ValueError):
        avg.add(10, 1, 3, 3, world(0, 0), now=0.0)


def test_quality_image_scaling():
    img = quality_image(np.array([[-0.5, 0.0, 0.5, 1.0, 2.0, np.nan]]))
    assert img.dtype == np.uint8 and img.tolist() == [[0, 0, 128, 255, 255, 0]]


def test_shipped_network_grasps_a_clean_single_log_along_its_axis():
    """The whole pure chain with the shipped weights: render, normalise, network, post-process, eq. 2.5."""
    from models.grasp.dataset import normalise_depth
    from models.grasp.inference import WEIGHTS_DIR, load_network, maps_for, post_process
    model = load_network(WEIGHTS_DIR / "ours.pt", channels_last=True)
    rng = np.random.default_rng(4)
    for _ in range(3):
        yaw, centre = rng.uniform(-math.pi, math.pi), np.array([*rng.uniform(-2, 2, 2), 0.15])
        logs = Cylinders.from_rpy([centre], [[0, 0, yaw]], [2.5], [0.3])
        position, rotation = look_down_pose(centre, 3.0, yaw - 0.79)
        view = view_of(logs, position, rotation)
        g = to_world(post_process(*maps_for(model, normalise_depth(view.depth))), view)
        axis = np.array([math.cos(yaw), math.sin(yaw)])
        rel = g.position[:2] - centre[:2]
        assert abs(axis[0] * rel[1] - axis[1] * rel[0]) < 0.15          # on the log
        assert abs(axis @ rel) < (0.9 * 2.5 - 0.22) / 2                 # within its graspable part
        assert angle_difference(g.yaw, yaw) < math.radians(15)
