"""The grasp service as a real process over real Zenoh, with the shipped weights."""
import math
import time

import numpy as np
import pytest

from cameras import Cylinders, d435_depth, look_down_pose, quaternion_from_rotation, render_depth
from models.grasp.metrics import angle_difference
from schemas import codec
from tests import procs

CAM = d435_depth(300, 300)


def virtual_depth(depth, position, rotation, request_id, cluster_id=3, view_index=0, view_count=1, t=1.0,
                  camera=CAM):
    frame = "virtual_camera_optical_frame"
    return codec.msgtype("loader_msgs/msg/VirtualDepth")(
        header=codec.header(t, "base_link"), depth=codec.image_from_array(depth, "32FC1", t, frame),
        info=codec.camera_info(camera.width, camera.height, camera.fx, camera.fy, camera.cx, camera.cy, t, frame),
        camera_pose=codec.pose(position, quaternion_from_rotation(rotation)),
        cluster_id=cluster_id, view_index=view_index, view_count=view_count, request_id=request_id)


def along_log(grasp, centre, yaw, length):
    """Distance of the grasp from the log's axis in plan, and how far along it (from the centre)."""
    axis = np.array([math.cos(yaw), math.sin(yaw)])
    rel = np.array([grasp.position.x, grasp.position.y]) - centre[:2]
    return abs(axis[0] * rel[1] - axis[1] * rel[0]), abs(axis @ rel)


@pytest.mark.slow
def test_grasp_service_answers_virtual_depth_and_refuses_malformed(zenoh_ns, wall_config):
    centre, yaw, length, diameter = np.array([5.0, 1.0, 0.15]), 0.6, 2.5, 0.3
    logs = Cylinders.from_rpy([centre], [[0, 0, yaw]], [length], [diameter])
    z = procs.session()
    try:
        grasps_sub, grasps = procs.typed_sub(z, "grasp")
        quality_sub, qualities = procs.typed_sub(z, "grasp_quality")
        send = procs.typed_pub(z, "virtual_depth")
        with procs.running("services.grasp", "--config", str(wall_config), zsession=z, timeout=60) as proc:
            position, rotation = look_down_pose(centre, 3.0, yaw - 0.79)     # as the rendering service aims
            depth = render_depth(CAM, position, rotation, logs)
            send(virtual_depth(depth[:200], position, rotation, request_id=1))              # wrong size
            procs.health_when(z, "grasp", lambda h: h.malformed == 1)
            time.sleep(1.1)                      # the runtime logs malformed input once a second per key
            send(virtual_depth(np.full_like(depth, np.nan), position, rotation, request_id=2))   # all NaN
            send(virtual_depth(depth, position, rotation, request_id=41, cluster_id=9))
            g = grasps.get(timeout=20)
            assert (g.request_id, g.cluster_id) == (41, 9)
            off_axis, from_centre = along_log(g, centre, yaw, length)
            assert off_axis < diameter / 2 and from_centre < length / 4, (g.position, g.yaw)
            assert angle_difference(g.yaw, yaw) < math.radians(15)
            assert g.position.z == pytest.approx(diameter, abs=0.05)        # the top of the log
            assert 0 <= g.image_x < 300 and 0 <= g.image_y < 300 and g.image_length > 0
            q = qualities.get(timeout=5)
            assert (q.width, q.height, q.encoding) == (300, 300, "mono8")
            img = codec.array_from_image(q)
            # the grasp is the middle of the quality ridge, on it though not always at its peak
            assert img[int(round(g.image_y)), int(round(g.image_x))] >= 0.5 * img.max() > 0

            # two views of one request: one averaged grasp
            views = [look_down_pose(centre, 3.0, yaw - 0.79 + d) for d in (0.0, 0.1)]
            for k, (p, r) in enumerate(views):
                send(virtual_depth(render_depth(CAM, p, r, logs), p, r, request_id=42, view_index=k, view_count=2))
            g2 = grasps.get(timeout=20)
            assert g2.request_id == 42 and angle_difference(g2.yaw, yaw) < math.radians(15)
            # no grasp for the bad images or twice for one request: the next request's is the next one
            send(virtual_depth(depth, position, rotation, request_id=43, cluster_id=9))
            assert (grasps.get(timeout=20).request_id, grasps.empty()) == (43, True)
            health = procs.query_health(z, "grasp")
            assert health.malformed == 2 and health.errors == 0
            assert proc.poll() is None
        assert "300x300" in proc.output and "no valid pixel" in proc.output, proc.output[-3000:]
    finally:
        z.close()
