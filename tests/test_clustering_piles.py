"""Pile clustering (3.2): complete linkage cut at 2 m, centres, target nearest the base."""
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.cluster.hierarchy import fcluster, linkage

from schemas import codec
from services.clustering.clusters import cluster_labels, cluster_message, piles
from services.clustering.settings import Settings


def partition(labels):
    groups = {}
    for i, label in enumerate(labels):
        groups.setdefault(label, set()).add(i)
    return {frozenset(g) for g in groups.values()}


@st.composite
def layouts(draw):
    """Logs scattered around a few pile centres on a 20 m yard, so piles touch and overlap."""
    n_piles = draw(st.integers(1, 5))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    centres = rng.uniform(-10, 10, size=(n_piles, 2))
    counts = [draw(st.integers(1, 6)) for _ in range(n_piles)]
    spread = draw(st.floats(0.2, 2.0))
    xy = np.concatenate([c + rng.normal(0, spread, size=(k, 2)) for c, k in zip(centres, counts)])
    z = rng.uniform(0.05, 1.0, size=(len(xy), 1))
    return np.hstack([xy, z])


@settings(max_examples=200, deadline=None)
@given(layouts())
def test_equals_scipy_complete_linkage_cut_at_2m(points):
    ours = partition(cluster_labels(points, 2.0))
    if len(points) == 1:
        assert ours == {frozenset({0})}
        return
    reference = partition(fcluster(linkage(points, method="complete"), t=2.0, criterion="distance"))
    assert ours == reference
    for group in ours:  # complete linkage: every pair inside a pile is within the threshold
        idx = sorted(group)
        d = np.linalg.norm(points[idx][:, None] - points[idx][None], axis=-1)
        assert d.max() <= 2.0


def make_log(x, y, z=0.15, confidence=0.9, ident=0):
    Point = codec.msgtype("geometry_msgs/msg/Point")
    Quaternion = codec.msgtype("geometry_msgs/msg/Quaternion")
    Pose = codec.msgtype("geometry_msgs/msg/Pose")
    return codec.msgtype("loader_msgs/msg/Log")(
        id=ident, pose=Pose(position=Point(x=x, y=y, z=z), orientation=Quaternion(x=0, y=0, z=0, w=1)),
        roll=0.0, pitch=0.0, yaw=0.0, length=2.0, diameter=0.25, confidence=confidence,
        visible_fraction=1.0)


def log_array(logs):
    Header = codec.msgtype("std_msgs/msg/Header")
    Time = codec.msgtype("builtin_interfaces/msg/Time")
    return codec.msgtype("loader_msgs/msg/LogArray")(
        header=Header(stamp=Time(sec=12, nanosec=5), frame_id="base"), logs=logs)


def test_target_is_the_pile_nearest_the_base_and_centres_are_means():
    far = [make_log(8.0, 0.0, ident=0), make_log(8.5, 0.5, ident=1)]
    near = [make_log(3.0, 3.0, ident=2), make_log(3.4, 2.0, ident=3), make_log(2.6, 2.6, ident=4)]
    msg = cluster_message(log_array(far + near), Settings())
    assert msg.target_index == 0 and len(msg.clusters) == 2
    target = msg.clusters[0]
    assert sorted(log.id for log in target.logs) == [2, 3, 4]
    assert target.centre.x == pytest.approx(3.0) and target.centre.y == pytest.approx(7.6 / 3)
    assert target.distance_to_base == pytest.approx(math.hypot(3.0, 7.6 / 3, 0.15))
    assert msg.clusters[1].distance_to_base > target.distance_to_base
    assert msg.header.stamp.sec == 12
    # the message survives the wire
    assert codec.decode(codec.encode(msg), "loader_msgs/msg/LogClusters").target_index == 0


def test_no_logs_gives_no_target_and_low_confidence_logs_are_left_out():
    assert cluster_message(log_array([]), Settings()).target_index == -1
    msg = cluster_message(log_array([make_log(1, 0, confidence=0.1), make_log(5, 5, confidence=0.9, ident=1)]),
                          Settings(min_confidence=0.5))
    assert len(msg.clusters) == 1 and msg.clusters[0].logs[0].id == 1


def test_piles_order_and_non_finite_input():
    points = np.array([[5.0, 0, 0], [0.5, 0, 0], [5.5, 0, 0]])
    assert [list(p) for p in piles(points, 2.0)] == [[1], [0, 2]]
    with pytest.raises(ValueError):
        cluster_labels(np.array([[0, 0, np.nan], [1, 1, 1]]), 2.0)
    with pytest.raises(ValueError):
        Settings(distance_threshold=0)
