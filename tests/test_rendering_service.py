"""The virtual rendering service as a real process over real Zenoh."""
import time

import numpy as np
import pytest

from schemas import codec
from tests import procs
from tests.test_rendering_view import cluster_message

SPECS = [(4.0, 0.5, 0.12, 0.5, 2.4, 0.24), (4.1, 0.75, 0.13, 0.52, 2.8, 0.26)]


@pytest.mark.slow
def test_rendering_service_answers_targets_and_requests(zenoh_ns, wall_config):
    z = procs.session()
    try:
        depth_sub, depths = procs.typed_sub(z, "virtual_depth")
        send_target = procs.typed_pub(z, "target_cluster")
        send_request = procs.typed_pub(z, "render_request")
        with procs.running("services.rendering", "--config", str(wall_config), zsession=z) as proc:
            send_target(cluster_message(SPECS, cluster_id=0))
            msg = depths.get(timeout=10)
            assert (msg.request_id, msg.cluster_id, msg.view_index, msg.view_count) == (0, 0, 0, 1)
            depth = codec.array_from_image(msg.depth)
            assert depth.shape == (300, 300) and np.nanmin(depth) < msg.camera_pose.position.z - 0.1

            empty = cluster_message(SPECS, cluster_id=5)
            empty.logs = []
            send_request(codec.msgtype("loader_msgs/msg/RenderRequest")(
                header=codec.header(2.0), request_id=6, cluster=empty))
            send_request(codec.msgtype("loader_msgs/msg/RenderRequest")(
                header=codec.header(2.0), request_id=7, cluster=cluster_message(SPECS, cluster_id=4)))
            msg = depths.get(timeout=10)
            assert (msg.request_id, msg.cluster_id) == (7, 4)
            # positive control: the next request's depth is the next to arrive (nothing for 6 or 7 since)
            send_request(codec.msgtype("loader_msgs/msg/RenderRequest")(
                header=codec.header(3.0), request_id=8, cluster=cluster_message(SPECS, cluster_id=3)))
            assert (depths.get(timeout=10).request_id, depths.empty()) == (8, True)
            health = procs.query_health(z, "rendering")
            assert health.malformed == 1 and health.errors == 0 and proc.poll() is None
    finally:
        z.close()
