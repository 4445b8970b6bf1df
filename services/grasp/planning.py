"""Pure parts of the grasp service: input checks, image grasp -> world grasp (eq. 2.5), view averaging."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from cameras import PinholeCamera, rotation_from_quaternion
from models.grasp.inference import ImageGrasp


@dataclass(frozen=True)
class View:
    """One virtual depth image with its camera, checked."""
    depth: np.ndarray          # (H, W) float32 planar depth, metres, NaN = no return
    camera: PinholeCamera
    position: np.ndarray       # optical frame origin in the base frame
    rotation: np.ndarray       # columns: optical x, y, z axes in the base frame


def check_view(depth: np.ndarray, camera: PinholeCamera, position, quaternion_xyzw, size: int) -> View:
    """Refuse what the network cannot take: wrong size, no valid depth, a broken camera or pose."""
    depth = np.asarray(depth)
    if depth.ndim != 2 or depth.shape != (size, size):
        raise ValueError(f"depth image is {'x'.join(map(str, depth.shape[::-1]))}, the network needs {size}x{size}")
    if (camera.width, camera.height) != (depth.shape[1], depth.shape[0]):
        raise ValueError(f"camera info is {camera.width}x{camera.height} but the depth image is "
                         f"{depth.shape[1]}x{depth.shape[0]}")
    if not (camera.fx > 0 and camera.fy > 0 and math.isfinite(camera.cx) and math.isfinite(camera.cy)):
        raise ValueError(f"camera intrinsics unusable: fx={camera.fx}, fy={camera.fy}, cx={camera.cx}, cy={camera.cy}")
    depth = depth.astype(np.float32)
    valid = np.isfinite(depth) & (depth > 0)
    if not valid.any():
        raise ValueError("depth image has no valid pixel (all NaN, infinite or non-positive)")
    position = np.asarray(position, dtype=float).reshape(3)
    if not np.all(np.isfinite(position)):
        raise ValueError(f"camera position {position.tolist()} is not finite")
    rotation = rotation_from_quaternion(*quaternion_xyzw)      # raises on a zero quaternion
    return View(np.where(valid, depth, np.nan).astype(np.float32), camera, position, rotation)


@dataclass(frozen=True)
class WorldGrasp:
    position: np.ndarray    # (3,) base frame, on the log surface under the best pixel
    yaw: float              # grapple yaw about base z: the log axis, the tongs close across it
    quality: float
    image: ImageGrasp
    image_length: float     # tong width in pixels at the grasp depth


def wrap_half_turn(angle: float) -> float:
    """An angle modulo pi, in [-pi/2, pi/2)."""
    return (angle + math.pi / 2) % math.pi - math.pi / 2


def to_world(grasp: ImageGrasp, view: View, depth_window: int = 5, tong_width: float = 0.22) -> WorldGrasp:
    """Eq. 2.5, g = T_C^W T_I^C(g~): deproject the best pixel at its depth through the intrinsics,
    then move it and the grasp direction into the base frame with the camera pose.

    The depth is the median of the valid pixels in a window around the grasp pixel (single-pixel
    holes or edges do not throw the grasp off). The image angle (counter-clockwise from image
    right with image y up, models/grasp/metrics.py) becomes a direction at that depth, then a yaw
    about base z of its horizontal part.
    """
    h, w = view.depth.shape
    u, v = int(round(grasp.x)), int(round(grasp.y))
    r = depth_window // 2
    patch = view.depth[max(0, v - r):v + r + 1, max(0, u - r):u + r + 1]
    patch = patch[np.isfinite(patch)]
    if not patch.size:
        raise ValueError(f"no valid depth within {depth_window} px of the grasp pixel ({u}, {v})")
    z = float(np.median(patch))
    cam = view.camera
    point = cam.deproject(grasp.x, grasp.y, z)
    step = 10.0  # px along the grasp angle; any length gives the same direction at one depth
    du, dv = step * math.cos(grasp.angle), -step * math.sin(grasp.angle)
    ahead = cam.deproject(grasp.x + du, grasp.y + dv, z)
    position = view.rotation @ point + view.position
    direction = view.rotation @ (ahead - point)
    if math.hypot(direction[0], direction[1]) < 1e-9:
        raise ValueError("grasp direction is vertical in the base frame (camera looking sideways)")
    yaw = wrap_half_turn(math.atan2(direction[1], direction[0]))
    return WorldGrasp(position, yaw, grasp.quality, grasp, tong_width * cam.fx / z)


def average_grasps(grasps: list[WorldGrasp]) -> tuple[np.ndarray, float, float]:
    """Mean position, yaw averaged modulo pi (on doubled angles) and mean quality of several views."""
    if not grasps:
        raise ValueError("no grasps to average")
    position = np.mean([g.position for g in grasps], axis=0)
    c = sum(math.cos(2 * g.yaw) for g in grasps)
    s = sum(math.sin(2 * g.yaw) for g in grasps)
    yaw = wrap_half_turn(0.5 * math.atan2(s, c)) if math.hypot(c, s) > 1e-9 else grasps[0].yaw
    return position, yaw, float(np.mean([g.quality for g in grasps]))


def quality_image(quality_map: np.ndarray) -> np.ndarray:
    """The smoothed quality map as mono8 for viewing: 0..1 -> 0..255, clipped."""
    return np.round(np.clip(np.nan_to_num(quality_map, nan=0.0), 0.0, 1.0) * 255).astype(np.uint8)


@dataclass
class _Pending:
    started: float
    count: int
    views: dict = field(default_factory=dict)   # view_index -> WorldGrasp


class ViewAverager:
    """Collects the views of one request (same request_id and cluster_id) until view_count arrived."""

    def __init__(self, timeout_s: float):
        self.timeout_s = timeout_s
        self._pending: dict[tuple[int, int], _Pending] = {}

    def add(self, request_id: int, cluster_id: int, view_index: int, view_count: int,
            grasp: WorldGrasp, now: float) -> list[WorldGrasp] | None:
        """The request's grasps in view order once complete, else None."""
        if view_count <= 1:
            return [grasp]
        if view_index >= view_count:
            raise ValueError(f"view_index {view_index} is not below view_count {view_count}")
        key = (request_id, cluster_id)
        entry = self._pending.get(key)
        if entry is None or entry.count != view_count or view_index in entry.views:
            entry = self._pending[key] = _Pending(now, view_count)   # a new render of the same id
        entry.views[view_index] = grasp
        if len(entry.views) < view_count:
            return None
        del self._pending[key]
        return [entry.views[i] for i in sorted(entry.views)]

    def expire(self, now: float) -> list[tuple[int, int, int, int]]:
        """Drop requests older than the timeout: (request_id, cluster_id, views got, view_count) each."""
        old = [k for k, e in self._pending.items() if now - e.started > self.timeout_s]
        dropped = [(k[0], k[1], len(self._pending[k].views), self._pending[k].count) for k in old]
        for k in old:
            del self._pending[k]
        return dropped
