"""Where the held logs lie in the tongs, seen by the crane camera at the count pose (pure).

A load is placed in the bunk by its logs' centres, not by the grasp centre: a log whose centre
lands over the gap between the bolsters tips into it. The map says where the logs lay before the
grasp, but the second and third logs of a load are caught wherever the tongs met them (yard seed
914: one held 0.96 m off the grasp centre, pitched 0.6 rad, where the map saw no offset). At
the count pose the load hangs still in the crane camera's view, and perception fits the held
logs as it fits logs on the ground: their centres along the hinge axis are measured there.
"""
from __future__ import annotations

import math

import numpy as np


def logs_in_tongs(logs, centre, hinge_yaw: float, lateral_m: float, below_m: float,
                  above_m: float, centre_dz_m: float, min_length_m: float) -> list[float]:
    """The along-axis offsets (m, from `centre` along `hinge_yaw`) of the perceived logs held in
    the tongs: within `lateral_m` of the hinge axis across it, from `below_m` under the grasp
    centre (a log caught by an end hangs pitched, its centroid low) to `above_m` over it (above
    are the tongs' own arms, which the body mask misses while the grapple swings), and no farther
    along than half their length, and seen whole: at least `min_length_m` long (a piece of a log,
    its middle hidden by the tongs, has a centroid of its own: yard seed 909 placed a log by one
    0.91 m off); nearest the grasp centre first (height and lateral gap). Empty unless the first
    lies within `centre_dz_m` of the grasp centre's height, where the tongs hold the log they
    closed on: under single logs perception also fitted something 0.5 m down (seed 914's
    recording), which must not stand in for a log a frame misses. `logs`: Log messages, base frame."""
    axis = np.array([math.cos(hinge_yaw), math.sin(hinge_yaw)])
    cx, cy, cz = (float(v) for v in centre)
    rows = []
    for log in logs:
        p = log.pose.position
        d = np.array([p.x - cx, p.y - cy])
        along = float(d @ axis)
        lateral = float(np.linalg.norm(d - along * axis))
        dz = p.z - cz
        if (lateral <= lateral_m and -below_m <= dz <= above_m and abs(along) <= 0.5 * log.length
                and log.length >= min_length_m):
            rows.append((abs(dz) + lateral, dz, along))
    rows.sort()
    if not rows or abs(rows[0][1]) > centre_dz_m:
        return []
    return [along for *_, along in rows]


def load_centre(offsets: list[float], window_m: float) -> float:
    """Where to put a load's logs' middle, from the grasp centre along the hinge axis (offsets:
    its logs', the best held first): halfway between the extreme logs, so that each lies as far
    inside the bolsters as it can, but no farther than `window_m` from the first log's centre. A
    load too long for the bed (logs caught far apart: yard seed 914 put a pair 1 m apart) keeps
    the log the tongs hold best on both bolsters, rather than both logs over the gap."""
    middle = 0.5 * (min(offsets) + max(offsets))
    return float(np.clip(middle, offsets[0] - window_m, offsets[0] + window_m))


def load_offset_seen(views: list[list[float]], count: int, window_m: float) -> float | None:
    """load_centre of a load of `count` logs over the count pose's views (each: logs_in_tongs of
    one frame, of which the `count` first are taken): the median over the views that saw any of
    the first log's offset and the extreme ones. None when none did."""
    seen = [v[:max(count, 1)] for v in views if v]
    if not seen:
        return None
    first, lo, hi = (float(np.median(column)) for column in zip(*((v[0], min(v), max(v)) for v in seen)))
    return load_centre([first, lo, hi], window_m)
