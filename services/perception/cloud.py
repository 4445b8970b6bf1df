"""An RGB-D frame as an organised point cloud in the crane base frame."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cameras import PinholeCamera


@dataclass
class Frame:
    """One crane camera frame, subsampled by `stride` for processing.

    depth is planar z in metres (NaN = no return); camera_position/rotation give the optical frame
    (columns of the rotation = optical axes) in the base frame, from encoder forward kinematics.
    """
    rgb: np.ndarray | None            # (H, W, 3) uint8 at full resolution, or None
    depth: np.ndarray                 # (H, W) float32 at full resolution
    camera: PinholeCamera             # full-resolution intrinsics
    camera_position: np.ndarray       # (3,)
    camera_rotation: np.ndarray       # (3, 3)
    stride: int = 2
    points: np.ndarray = field(init=False)   # (h, w, 3) base-frame points, NaN where no return
    valid: np.ndarray = field(init=False)    # (h, w) bool
    grid_camera: PinholeCamera = field(init=False)  # intrinsics of the subsampled grid

    def __post_init__(self):
        depth = np.asarray(self.depth, dtype=np.float32)
        if depth.ndim != 2 or depth.shape != (self.camera.height, self.camera.width):
            raise ValueError(f"depth {depth.shape} does not match the camera "
                             f"{self.camera.height}x{self.camera.width}")
        s = int(self.stride)
        if s < 1:
            raise ValueError(f"stride must be at least 1, got {s}")
        # Pixel (i, j) of the grid is pixel (s*i, s*j) of the frame.
        c = self.camera
        self.grid_camera = PinholeCamera((c.width + s - 1) // s, (c.height + s - 1) // s,
                                         c.fx / s, c.fy / s, c.cx / s, c.cy / s)
        z = depth[::s, ::s]
        self.valid = np.isfinite(z) & (z > 0)
        rays = _rays(self.grid_camera)
        with np.errstate(invalid="ignore"):
            optical = rays * np.where(self.valid, z, np.nan)[..., None]
        rot = np.asarray(self.camera_rotation, dtype=np.float32)
        self.points = optical @ rot.T + np.asarray(self.camera_position, dtype=np.float32)

    @property
    def grid_depth(self) -> np.ndarray:
        return np.asarray(self.depth, dtype=np.float32)[::self.stride, ::self.stride]

    def to_optical(self, points_base: np.ndarray) -> np.ndarray:
        """(N, 3) base-frame points -> optical frame."""
        return (np.asarray(points_base, dtype=float) - self.camera_position) @ self.camera_rotation

    def lookup(self, points_base: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Where base-frame points fall in the grid: (predicted depth, measured depth, in_image).

        measured depth is NaN where the pixel has no return or the point is outside the image.
        """
        optical = self.to_optical(points_base)
        z = optical[:, 2]
        cam = self.grid_camera
        with np.errstate(invalid="ignore", divide="ignore"):
            uv = cam.project(optical)
        u = np.round(uv[:, 0]).astype(np.int64, copy=False) if len(uv) else np.zeros(0, np.int64)
        v = np.round(uv[:, 1]).astype(np.int64, copy=False) if len(uv) else np.zeros(0, np.int64)
        inside = (z > 0) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
        measured = np.full(len(z), np.nan, dtype=np.float32)
        depth = self.grid_depth
        measured[inside] = depth[v[inside], u[inside]]
        return z, measured, inside


_ray_cache: dict[PinholeCamera, np.ndarray] = {}


def _rays(camera: PinholeCamera) -> np.ndarray:
    rays = _ray_cache.get(camera)
    if rays is None:
        if len(_ray_cache) > 8:
            _ray_cache.clear()
        rays = _ray_cache[camera] = camera.ray_grid().astype(np.float32)
    return rays
