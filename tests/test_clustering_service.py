"""The clustering service as a real process over real Zenoh."""
import time

import numpy as np
import pytest
import zenoh

from schemas import codec, keys

from tests import procs
from tests.test_clustering_piles import log_array, make_log


@pytest.mark.slow
def test_clustering_service_publishes_piles_and_target(zenoh_ns, wall_config):
    wall_config.write_text(wall_config.read_text().replace('source = "yard_map"', 'source = "logs"'))
    z = procs.session()
    try:
        clusters_sub, clusters = procs.typed_sub(z, "clusters")
        target_sub, targets = procs.typed_sub(z, "target_cluster")
        send = procs.typed_pub(z, "logs")
        with procs.running("services.clustering", "--config", str(wall_config), zsession=z) as proc:
            bad = log_array([make_log(float("nan"), 0.0)])
            send(bad)
            procs.health_when(z, "clustering", lambda h: h.malformed == 1)   # it keeps only the newest
            send(log_array([make_log(8.0, 0.0, ident=0), make_log(8.5, 0.5, ident=1),
                            make_log(3.0, 3.0, ident=2), make_log(3.4, 2.0, ident=3)]))
            msg = clusters.get(timeout=10)
            assert len(msg.clusters) == 2 and msg.target_index == 0
            target = targets.get(timeout=5)
            assert sorted(log.id for log in target.logs) == [2, 3] and target.id == 0
            send(log_array([]))                       # nothing seen: clusters, but no target
            assert clusters.get(timeout=5).target_index == -1
            # positive control: the next pile's target is the next target to arrive (none between)
            send(log_array([make_log(6.0, -2.0, ident=7), make_log(6.3, -2.4, ident=8)]))
            assert clusters.get(timeout=5).target_index == 0
            assert sorted(log.id for log in targets.get(timeout=5).logs) == [7, 8]
            assert targets.empty()
            health = procs.query_health(z, "clustering")
            assert health.malformed == 1 and health.errors == 0 and proc.poll() is None
    finally:
        z.close()


@pytest.mark.slow
def test_clustering_of_the_yard_map(zenoh_ns, wall_config):
    assert 'source = "yard_map"' in wall_config.read_text()   # as deployed
    z = procs.session()
    try:
        clusters_sub, clusters = procs.typed_sub(z, "clusters")
        send = procs.typed_pub(z, "yard_map")
        with procs.running("services.clustering", "--config", str(wall_config), zsession=z):
            # a malformed map is counted and changes nothing
            z.declare_publisher(keys.lookup("yard_map").expr, congestion_control=zenoh.CongestionControl.BLOCK).put(b"\x00\x01 not a yard map")
            procs.health_when(z, "clustering", lambda h: h.malformed == 1)
            assert clusters.empty()
            logs = log_array([make_log(8.0, 0.0, ident=4), make_log(3.0, 3.0, ident=5), make_log(3.4, 2.0, ident=6)])
            left = log_array([make_log(3.2, 2.5, ident=9)])   # left in the yard: not a target
            send(codec.msgtype("loader_msgs/msg/YardMap")(
                header=logs.header, logs=logs.logs, left=left.logs, left_reasons=["missed 2 times"],
                sector_bearings=np.zeros(1), sector_seen=np.zeros(1), sector_clear=np.zeros(1, bool),
                area_clear=False))
            msg = clusters.get(timeout=10)
            assert [sorted(l.id for l in c.logs) for c in msg.clusters] == [[5, 6], [4]]
            assert msg.header.stamp == logs.header.stamp
    finally:
        z.close()
