"""Pile clustering (thesis 3.2): complete-linkage agglomerative clustering of log centroids."""
from __future__ import annotations

import math

import numpy as np
from sklearn.cluster import AgglomerativeClustering

from schemas import codec

from .settings import Settings


def cluster_labels(points: np.ndarray, distance_threshold: float) -> np.ndarray:
    """Cluster label of each (N, 3) point: complete linkage, clusters merge while closer than the threshold."""
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(points) == 0:
        return np.zeros(0, dtype=int)
    if not np.all(np.isfinite(points)):
        raise ValueError("cluster_labels: centroids must be finite")
    if len(points) == 1:  # scikit-learn needs two samples
        return np.zeros(1, dtype=int)
    model = AgglomerativeClustering(n_clusters=None, distance_threshold=distance_threshold,
                                    linkage="complete", metric="euclidean")
    return model.fit_predict(points)


def piles(points: np.ndarray, distance_threshold: float) -> list[np.ndarray]:
    """Indices of the points in each pile, ordered by the distance of the pile centre to the origin.

    The first pile is the target (3.2: the cluster nearest the crane base origin). Ties are broken
    by the smallest member index so the order is deterministic.
    """
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    labels = cluster_labels(points, distance_threshold)
    groups = [np.flatnonzero(labels == label) for label in np.unique(labels)]
    return sorted(groups, key=lambda idx: (float(np.linalg.norm(points[idx].mean(axis=0))), int(idx[0])))


def _centroid(log) -> tuple[float, float, float]:
    p = log.pose.position
    return p.x, p.y, p.z


def cluster_message(log_array, settings: Settings):
    """LogArray -> LogClusters (target first, target_index 0; -1 when no logs)."""
    logs = [log for log in log_array.logs if log.confidence >= settings.min_confidence]
    points = np.array([_centroid(log) for log in logs], dtype=float).reshape(-1, 3)
    if not np.all(np.isfinite(points)):
        raise ValueError("a log centroid is not finite")
    Point = codec.msgtype("geometry_msgs/msg/Point")
    LogCluster = codec.msgtype("loader_msgs/msg/LogCluster")
    clusters = []
    for rank, idx in enumerate(piles(points, settings.distance_threshold)):
        centre = points[idx].mean(axis=0)
        clusters.append(LogCluster(
            id=rank,
            centre=Point(x=float(centre[0]), y=float(centre[1]), z=float(centre[2])),
            distance_to_base=float(math.sqrt(float(centre @ centre))),
            logs=[logs[i] for i in idx],
        ))
    return codec.msgtype("loader_msgs/msg/LogClusters")(
        header=log_array.header, clusters=clusters, target_index=0 if clusters else -1)
