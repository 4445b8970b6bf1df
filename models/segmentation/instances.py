"""The log segmenter's targets and post-processing, in numpy and OpenCV only (perception uses the
post-processing without torch).

The network gives per pixel P(log) and a core score: how far inside its own log the pixel lies,
from 0 at any edge (the ground, another log, an occluder) to 1 on the log's centre line. Cores
(core > CORE_THRESHOLD) of touching logs do not touch, so they are the instances; the other log
pixels go to the nearest core within GROW_PX.
"""
from __future__ import annotations

import cv2
import numpy as np

CORE_THRESHOLD = 0.5
GROW_PX = 6
MIN_CORE_PX = 3
NOT_LOG = -1          # a pixel that is no log
UNASSIGNED_LOG = -2   # a log pixel near no core


def core_target(instances: np.ndarray) -> np.ndarray:
    """(h, w) instance ids (0 none) -> core score per pixel: the distance to the nearest pixel of
    anything else, over the log's half width (its 90th-percentile distance), at most 1."""
    out = np.zeros(instances.shape, np.float32)
    for value in np.unique(instances):
        if value == 0:
            continue
        mask = instances == value
        distance = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, 3)
        half_width = max(float(np.percentile(distance[mask], 90)), 1.0)
        out[mask] = np.minimum(distance[mask] / half_width, 1.0)
    return out


def instances_from_outputs(log_probability: np.ndarray, core: np.ndarray, candidate: np.ndarray) -> np.ndarray:
    """(h, w) P(log) and core score -> labels 0.. per log instance, UNASSIGNED_LOG, NOT_LOG."""
    log = (log_probability > 0.5) & candidate
    cores = log & (core > CORE_THRESHOLD)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(cores.astype(np.uint8), connectivity=4)
    keep = stats[:, cv2.CC_STAT_AREA] >= MIN_CORE_PX
    keep[0] = False
    remap = np.full(count, -1, np.int32)
    remap[keep] = np.arange(int(keep.sum()), dtype=np.int32)
    core_labels = remap[labels]
    out = np.full(log.shape, NOT_LOG, np.int32)
    if not keep.any():
        out[log] = UNASSIGNED_LOG
        return out
    # every pixel's nearest core pixel (distanceTransformWithLabels labels the zero pixels)
    distance, nearest = cv2.distanceTransformWithLabels((core_labels < 0).astype(np.uint8), cv2.DIST_L2, 3,
                                                        labelType=cv2.DIST_LABEL_PIXEL)
    ys, xs = np.nonzero(core_labels >= 0)
    owner = np.full(int(nearest.max()) + 1, -1, np.int32)
    owner[nearest[ys, xs]] = core_labels[ys, xs]
    out[log] = np.where(distance[log] <= GROW_PX, owner[nearest[log]], UNASSIGNED_LOG)
    return out
