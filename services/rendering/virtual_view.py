"""The virtual view of a pile (thesis 3.3, 4.5): clean cylinders, a bounding cuboid, a D435 camera
above it turned to the yaw the grasp network likes, raised until the pile is inside the frame."""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from cameras import Cylinders, PinholeCamera, d435_depth, look_down_pose, render_depth
from crane.kinematics import wrap_angle

from .settings import Settings


@dataclass(frozen=True)
class View:
    depth: np.ndarray         # (H, W) float32 planar depth, metres
    camera: PinholeCamera
    position: np.ndarray      # optical frame in the base frame
    rotation: np.ndarray      # columns: optical x, y, z in the base frame
    height: float             # camera above the cuboid centre, m
    yaw: float
    renders: int              # renders Algorithm 1 needed
    contained: bool           # False when max_height was reached with edges still outside


def virtual_logs(centres, rpy, lengths, diameters, grapple_width: float, margin_fraction: float,
                 min_length: float) -> Cylinders:
    """The pile as perfect cylinders, each shortened by the grapple width and a fraction of its length."""
    lengths = np.asarray(lengths, dtype=float).reshape(-1)
    short = np.maximum(lengths * (1.0 - margin_fraction) - grapple_width, np.minimum(lengths, min_length))
    return Cylinders.from_rpy(centres, rpy, short, diameters)


def bounding_cuboid(logs: Cylinders) -> tuple[np.ndarray, np.ndarray]:
    """(min, max) corners of the box holding every log end (eq. 3.1: p = p_L + R_L [+-L/2, 0, 0])."""
    half = (logs.lengths / 2.0)[:, None] * logs.axes
    ends = np.concatenate([logs.centres - half, logs.centres + half])
    return ends.min(axis=0), ends.max(axis=0)


def dominant_yaw(logs: Cylinders) -> float:
    """Length-weighted mean direction of the logs' plan axes, modulo pi (angles doubled)."""
    plan = logs.axes[:, :2]
    weight = logs.lengths * np.linalg.norm(plan, axis=1)
    angle = np.arctan2(plan[:, 1], plan[:, 0])
    c, s = float(np.sum(weight * np.cos(2 * angle))), float(np.sum(weight * np.sin(2 * angle)))
    if math.hypot(c, s) < 1e-9:
        return float(angle[np.argmax(weight)]) if len(angle) else 0.0
    return 0.5 * math.atan2(s, c)


def edges_outside(depth: np.ndarray, inner_box: int, low: int, high: int) -> bool:
    """Algorithm 1's test: any Canny edge pixel outside the centred inner box."""
    finite = np.isfinite(depth)
    if not finite.any():
        return False
    near, far = float(depth[finite].min()), float(depth[finite].max())
    filled = np.where(finite, depth, far + 0.5 if far > near else far + 1.0)   # nothing seen = far
    span = float(filled.max()) - near
    if span <= 0:
        return False
    img = np.round(255.0 * (filled - near) / span).astype(np.uint8)
    edges = cv2.Canny(img, low, high)
    h, w = depth.shape
    top, left = (h - inner_box) // 2, (w - inner_box) // 2
    edges[top:top + inner_box, left:left + inner_box] = 0
    return bool(edges.any())


def ends_height(logs: Cylinders, centre: np.ndarray, rotation: np.ndarray, camera: PinholeCamera,
                inner_box: int) -> float:
    """Height above the cuboid centre from which the top end point of every log (the middle of
    each end's upper rim) projects inside the inner box."""
    half = (logs.lengths / 2.0)[:, None] * logs.axes
    tops = np.concatenate([logs.centres - half, logs.centres + half])
    tops[:, 2] += np.concatenate([logs.diameters, logs.diameters]) / 2.0
    rel = tops - centre
    x = rel @ rotation[:, 0]
    y = rel @ rotation[:, 1]
    # inside the box: |x| * f / depth <= half box, depth = camera z - point z
    half_box = inner_box / 2.0
    need = np.maximum(np.abs(x) * camera.fx, np.abs(y) * camera.fy) / half_box + rel[:, 2]
    return float(need.max()) if len(need) else 0.0


def place_camera(logs: Cylinders, yaw: float, s: Settings, camera: PinholeCamera | None = None,
                 shortcut: bool = True) -> View:
    """Algorithm 1 at one camera yaw: 3 m above the cuboid centre, raised 10 cm at a time until
    no Canny edge lies outside the inner box, at most to max_height.

    Besides the edges, every log's end points must project inside the inner box: a log wholly
    outside the first view makes no edge at all, and Algorithm 1 alone would stop with it unseen.
    shortcut: start at the first 10 cm step where the end points are inside (every lower step
    fails that test without a render); the answer is the same step as the plain loop's.
    """
    camera = camera or d435_depth(s.image_size, s.image_size)
    lo, hi = bounding_cuboid(logs)
    centre = (lo + hi) / 2.0
    _, rotation = look_down_pose(centre, s.start_height, yaw)
    steps_max = int(math.floor((s.max_height - s.start_height) / s.step + 1e-9))
    need = ends_height(logs, centre, rotation, camera, s.inner_box)
    renders = 0

    def render(k):
        nonlocal renders
        renders += 1
        height = s.start_height + k * s.step
        position, _ = look_down_pose(centre, height, yaw)
        depth = render_depth(camera, position, rotation, logs, ground=s.ground)
        outside = height < need or edges_outside(depth, s.inner_box, s.canny_low, s.canny_high)
        return height, position, depth, outside

    k = 0
    if shortcut:
        k = int(np.clip(math.ceil((need - s.start_height) / s.step - 1e-9), 0, steps_max))
    height, position, depth, outside = render(k)
    while outside and k < steps_max:
        k += 1
        height, position, depth, outside = render(k)
    return View(depth, camera, position, rotation, height, yaw, renders, not outside)


def view_yaws(logs: Cylinders, s: Settings) -> list[float]:
    """Camera yaw of each view: dominant log yaw minus yaw_offset (4.5.2), plus each view offset."""
    base = dominant_yaw(logs) - s.yaw_offset if s.align_yaw else 0.0
    return [wrap_angle(base + offset) for offset in s.view_yaw_offsets]


def render_views(logs: Cylinders, s: Settings) -> list[View]:
    if len(logs) == 0:
        raise ValueError("the pile has no logs to render")
    return [place_camera(logs, yaw, s) for yaw in view_yaws(logs, s)]


def logs_from_cluster(cluster, s: Settings, grapple_width: float) -> Cylinders:
    """Virtual cylinders of a loader_msgs/LogCluster's logs; non-finite or empty input raises ValueError."""
    if not cluster.logs:
        raise ValueError(f"cluster {cluster.id} has no logs")
    centres = np.array([[l.pose.position.x, l.pose.position.y, l.pose.position.z] for l in cluster.logs])
    rpy = np.array([[l.roll, l.pitch, l.yaw] for l in cluster.logs])
    lengths = np.array([l.length for l in cluster.logs])
    diameters = np.array([l.diameter for l in cluster.logs])
    if not (np.all(np.isfinite(centres)) and np.all(np.isfinite(rpy)) and np.all(np.isfinite(lengths))
            and np.all(np.isfinite(diameters))):
        raise ValueError(f"cluster {cluster.id}: a log has a non-finite pose or size")
    if np.any(lengths <= 0) or np.any(diameters <= 0):
        raise ValueError(f"cluster {cluster.id}: a log has a non-positive length or diameter")
    return virtual_logs(centres, rpy, lengths, diameters, grapple_width, s.length_margin_fraction,
                        s.min_length)
