"""What the crane camera sees of the yard at a slew angle: its frustum's footprint on the ground,
less what the crane's own boom hides. The yard map uses it to plan the scan that covers the whole
reachable area and to know which mapped logs a view should have seen.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from crane import description as desc
from crane.kinematics import CraneModel

from .pinhole import PinholeCamera

# The boom as capsules between these frames' origins (the parked boom and the hanging grapple).
BOOM_CHAIN = ("main_boom_link", "outer_boom_link", "telescope_link", "boom_tip", "grasp_centre")
BOOM_RADIUS_M = 0.35


@dataclass(frozen=True)
class YardArea:
    """Ground sample points of the reachable area: a ring about the slew axis over the slewing
    range, without the bunk (logs there are loaded, and perception leaves the bunk out)."""
    radius: tuple[float, float]
    step_m: float = 0.25
    bunk_margin_m: float = 0.6

    def points(self) -> np.ndarray:
        """(N, 3) ground points on a polar grid, z = 0."""
        axis_x = desc.DH_TABLE[0].a
        lo, hi = desc.JOINT_LIMITS["slew"]
        out = []
        for r in np.arange(self.radius[0], self.radius[1] + 1e-9, self.step_m):
            n = max(2, int(math.ceil((hi - lo) * r / self.step_m)) + 1)
            for b in np.linspace(lo, hi, n):
                out.append((axis_x + r * math.cos(b), r * math.sin(b), 0.0))
        pts = np.array(out)
        return pts[~in_bunk_area(pts, self.bunk_margin_m)]


def in_bunk_area(points: np.ndarray, margin: float) -> np.ndarray:
    b = desc.BUNK
    pts = np.asarray(points, float).reshape(-1, 3)
    return ((np.abs(pts[:, 0] - b.centre[0]) <= 0.5 * b.length + margin)
            & (np.abs(pts[:, 1] - b.centre[1]) <= 0.5 * b.width + margin))


def bearing_of(points: np.ndarray) -> np.ndarray:
    """Bearing about the slew axis of (N, >=2) base-frame points, rad."""
    pts = np.asarray(points, float).reshape(len(points), -1)
    return np.arctan2(pts[:, 1], pts[:, 0] - desc.DH_TABLE[0].a)


def _segment_distance(points: np.ndarray, origin: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance between each sight line origin -> point and the segment a-b (sampled along the line)."""
    t = np.linspace(0.05, 0.95, 19)
    rays = origin[None, None, :] + t[None, :, None] * (points[:, None, :] - origin[None, None, :])
    ab = b - a
    s = np.clip(((rays - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    closest = a + s[..., None] * ab
    return np.linalg.norm(rays - closest, axis=2).min(axis=1)


def behind_box(points: np.ndarray, origin: np.ndarray, lo, hi) -> np.ndarray:
    """Bool per (N, 3) point: the sight line from `origin` passes through the axis-aligned box
    [lo, hi] before it reaches the point (slab test; a point inside the box is not behind it)."""
    pts = np.asarray(points, float).reshape(-1, 3)
    origin, lo, hi = (np.asarray(v, float) for v in (origin, lo, hi))
    d = pts - origin
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - origin) / d, (hi - origin) / d
    inside_slab = (origin >= lo) & (origin <= hi)          # a sight line parallel to a slab
    t_in = np.where(d == 0, np.where(inside_slab, -np.inf, np.inf), np.minimum(t1, t2)).max(axis=1)
    t_out = np.where(d == 0, np.where(inside_slab, np.inf, -np.inf), np.maximum(t1, t2)).min(axis=1)
    return (t_out >= np.maximum(t_in, 0.0)) & (t_out < 1.0 - 1e-9)     # left the box before the point


class CraneCameraCoverage:
    """Visibility of ground points from the crane camera (crane description: mount, field of view,
    range) with the boom parked at `parked` (actuated joints; the slew is the view's)."""

    def __init__(self, parked: dict[str, float], max_range_m: float, edge_margin_px: float = 8.0,
                 crane: CraneModel | None = None):
        self.crane = crane or CraneModel()
        spec = desc.ZED2I
        self.camera = PinholeCamera.from_fov(spec.width, spec.height, spec.hfov_deg)
        self.near = spec.near
        self.max_range = min(max_range_m, spec.far)
        self.margin = edge_margin_px
        self.parked = dict(parked)

    def origin(self, slew: float) -> np.ndarray:
        """The camera's optical centre at `slew`, base frame."""
        return self.crane.camera_pose({**self.parked, "slew": float(slew)})[:3, 3].copy()

    def visible(self, points: np.ndarray, slew: float) -> np.ndarray:
        """Bool per (N, 3) base-frame point: in the image, in range and not behind the boom."""
        pts = np.asarray(points, float).reshape(-1, 3)
        joints = {**self.parked, "slew": float(slew)}
        pose = self.crane.camera_pose(joints)
        rot, origin = pose[:3, :3], pose[:3, 3]
        local = (pts - origin) @ rot            # base -> optical frame
        z = local[:, 2]
        ok = z > self.near
        uv = self.camera.project(np.where(ok[:, None], local, [0.0, 0.0, 1.0]))
        m = self.margin
        ok &= (uv[:, 0] >= m) & (uv[:, 0] <= self.camera.width - 1 - m)
        ok &= (uv[:, 1] >= m) & (uv[:, 1] <= self.camera.height - 1 - m)
        ok &= np.linalg.norm(pts - origin, axis=1) <= self.max_range
        if ok.any():
            frames = self.crane.frame_poses(joints, BOOM_CHAIN, plumb=True)
            chain = [frames[name][:3, 3] for name in BOOM_CHAIN]
            idx = np.flatnonzero(ok)
            hidden = np.zeros(len(idx), bool)
            for a, b in zip(chain, chain[1:]):
                hidden |= _segment_distance(pts[idx], origin, a, b) < BOOM_RADIUS_M
            ok[idx[hidden]] = False
        return ok
