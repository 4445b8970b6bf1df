"""Rendering maths for the plant's cameras: OpenGL matrices from an optical-frame pose and pinhole
intrinsics, metric depth from the depth buffer, and the grapple view's crop window.

The grapple view is the crane camera's own view cropped to a square around the grapple and
resampled to a small image, as a real deployment crops the ZED frame around the grapple position
it gets from encoder FK. Rendering the crop directly (an off-axis frustum through the same optical
centre) gives the same pixels a crop of a sharper sensor would, without rendering the full frame.
"""
from __future__ import annotations

import numpy as np

from cameras.pinhole import PinholeCamera


def view_matrix(pose: np.ndarray) -> list[float]:
    """Column-major OpenGL view matrix of an optical frame (z forward, x right, y down)."""
    rot, pos = pose[:3, :3], pose[:3, 3]
    # OpenGL camera axes in the world: x right, y up, z backward.
    gl = np.column_stack([rot[:, 0], -rot[:, 1], -rot[:, 2]])
    view = np.eye(4)
    view[:3, :3] = gl.T
    view[:3, 3] = -gl.T @ pos
    return view.T.reshape(-1).tolist()


def projection_matrix(k: PinholeCamera, near: float, far: float) -> list[float]:
    """Column-major OpenGL projection reproducing pinhole intrinsics (any principal point)."""
    # Frustum edges on the near plane, from pixel edges -0.5 and width - 0.5.
    left = near * (-0.5 - k.cx) / k.fx
    right = near * (k.width - 0.5 - k.cx) / k.fx
    top = near * (k.cy + 0.5) / k.fy
    bottom = near * (k.cy + 0.5 - k.height) / k.fy
    proj = np.array([
        [2 * near / (right - left), 0, (right + left) / (right - left), 0],
        [0, 2 * near / (top - bottom), (top + bottom) / (top - bottom), 0],
        [0, 0, -(far + near) / (far - near), -2 * far * near / (far - near)],
        [0, 0, -1, 0],
    ])
    return proj.T.reshape(-1).tolist()


def tiny_renderer_intrinsics(k: PinholeCamera) -> PinholeCamera:
    """PinholeCamera to hand the projection so pybullet's TinyRenderer images obey `k`.

    TinyRenderer samples pixel (u, v) at the window corner, half a pixel left of and below the
    pixel centre (measured against ground-plane depth, tests/test_plant_physics.py); shifting
    the principal point by that half pixel puts every sample on its pixel centre.
    """
    return PinholeCamera(k.width, k.height, k.fx, k.fy, k.cx - 0.5, k.cy + 0.5)


def metric_depth(buffer: np.ndarray, near: float, far: float, valid: tuple[float, float]
                 ) -> np.ndarray:
    """Planar depth (m, float32) from the OpenGL depth buffer; NaN outside the sensor's range."""
    d = np.asarray(buffer, dtype=np.float64)
    z = far * near / (far - (far - near) * d)
    z[(d >= 1.0) | (z < valid[0]) | (z > valid[1])] = np.nan
    return z.astype(np.float32)


def crop_window(k: PinholeCamera, point_cam: np.ndarray, window_m: float, min_px: float = 32.0
                ) -> tuple[float, float, float] | None:
    """Square crop (u0, v0, side, in pixel-edge coordinates of the full image) centred on a point
    given in the optical frame, `window_m` metres wide at its depth, kept inside the image.
    None when the point is behind the camera."""
    x, y, z = (float(c) for c in point_cam)
    if z <= 0.05:
        return None
    side = min(max(k.fx * window_m / z, min_px), float(min(k.width, k.height)))
    u = k.fx * x / z + k.cx + 0.5
    v = k.fy * y / z + k.cy + 0.5
    u0 = min(max(u - side / 2, 0.0), k.width - side)
    v0 = min(max(v - side / 2, 0.0), k.height - side)
    return u0, v0, side


def cropped_intrinsics(k: PinholeCamera, window: tuple[float, float, float], size: int) -> PinholeCamera:
    """PinholeCamera of the crop `window` of image `k` resampled to size x size pixels."""
    u0, v0, side = window
    scale = size / side
    return PinholeCamera(size, size, k.fx * scale, k.fy * scale,
                      (k.cx + 0.5 - u0) * scale - 0.5, (k.cy + 0.5 - v0) * scale - 0.5)
