"""Analytic virtual depth renderer: finite cylinders (logs) and the ground plane z = 0.

One implementation shared by the virtual rendering service and the grasp dataset generator.
Rays are intersected with each cylinder in closed form, vectorised over the pixels of the
cylinder's projected bounding box only, with a z-buffer; no rasteriser or physics engine.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .frames import rotation_from_rpy
from .pinhole import PinholeCamera

_NEAR = 1e-3  # metres; hits closer than this to the optical centre are ignored


@dataclass(frozen=True)
class Cylinders:
    """N finite cylinders in the base frame; each one's axis is its local x axis (its length)."""
    centres: np.ndarray    # (N, 3) metres
    axes: np.ndarray       # (N, 3) unit vectors along the length
    lengths: np.ndarray    # (N,) metres
    diameters: np.ndarray  # (N,) metres

    @classmethod
    def from_rotations(cls, centres, rotations, lengths, diameters) -> "Cylinders":
        rot = np.asarray(rotations, dtype=float).reshape(-1, 3, 3)
        return cls._make(centres, rot[:, :, 0], lengths, diameters)

    @classmethod
    def from_rpy(cls, centres, rpy, lengths, diameters) -> "Cylinders":
        """Orientation as XYZ Tait-Bryan angles (N, 3) roll, pitch, yaw (eq. 3.2)."""
        rpy = np.asarray(rpy, dtype=float).reshape(-1, 3)
        rot = rotation_from_rpy(rpy[:, 0], rpy[:, 1], rpy[:, 2]).reshape(-1, 3, 3)
        return cls._make(centres, rot[:, :, 0], lengths, diameters)

    @classmethod
    def _make(cls, centres, axes, lengths, diameters) -> "Cylinders":
        centres = np.asarray(centres, dtype=float).reshape(-1, 3)
        axes = np.asarray(axes, dtype=float).reshape(-1, 3)
        axes = axes / np.linalg.norm(axes, axis=1, keepdims=True)
        lengths = np.asarray(lengths, dtype=float).reshape(-1)
        diameters = np.asarray(diameters, dtype=float).reshape(-1)
        n = len(centres)
        if not (len(axes) == len(lengths) == len(diameters) == n):
            raise ValueError("cylinders: centres, orientations, lengths and diameters differ in count")
        if np.any(lengths <= 0) or np.any(diameters <= 0):
            raise ValueError("cylinders: lengths and diameters must be positive")
        return cls(centres, axes, lengths, diameters)

    def __len__(self) -> int:
        return len(self.centres)


_ray_cache: dict[PinholeCamera, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


def _rays(camera: PinholeCamera):
    """Flat float32 x and y of every pixel's ray (z = 1), and their |d|^2."""
    rays = _ray_cache.get(camera)
    if rays is None:
        if len(_ray_cache) > 8:
            _ray_cache.clear()
        grid = camera.ray_grid().astype(np.float32)
        x, y = grid[..., 0].ravel(), grid[..., 1].ravel()
        rays = _ray_cache[camera] = (x, y, x * x + y * y + np.float32(1.0))
    return rays


_BOX_SIGNS = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], dtype=float)


def _footprint(camera: PinholeCamera, centre, axis, half_length, radius):
    """Flat indices of the pixels inside the projection of the cylinder's bounding box."""
    ax, ay, az = axis
    # two unit vectors across the axis (np.cross is slow for single vectors)
    b1 = np.array([0.0, az, -ay]) if abs(ax) < 0.9 else np.array([-az, 0.0, ax])
    b1 /= np.sqrt(b1 @ b1)
    b2 = np.array([ay * b1[2] - az * b1[1], az * b1[0] - ax * b1[2], ax * b1[1] - ay * b1[0]])
    s = _BOX_SIGNS
    corners = centre + s[:, :1] * half_length * axis + s[:, 1:2] * radius * b1 + s[:, 2:] * radius * b2
    z = corners[:, 2]
    if np.all(z <= _NEAR):
        return None
    if np.any(z <= _NEAR):  # straddles the camera plane: test every pixel
        return _pixel_index(camera).ravel()
    uv = camera.project(corners)
    u0, v0 = np.floor(uv.min(axis=0)).astype(int)
    u1, v1 = np.ceil(uv.max(axis=0)).astype(int) + 1
    u0, v0 = max(u0, 0), max(v0, 0)
    u1, v1 = min(u1, camera.width), min(v1, camera.height)
    if u0 >= u1 or v0 >= v1:
        return None
    # the convex hull of the projected box, dilated by a pixel, bounds the cylinder's pixels
    mask = np.zeros((v1 - v0, u1 - u0), dtype=np.uint8)
    hull = cv2.convexHull(np.round(uv - (u0, v0)).astype(np.int32))
    cv2.fillConvexPoly(mask, hull, 1)
    mask = cv2.dilate(mask, _KERNEL)
    return _pixel_index(camera)[v0:v1, u0:u1][mask.view(bool)]


_KERNEL = np.ones((3, 3), np.uint8)
_index_cache: dict[tuple[int, int], np.ndarray] = {}


def _pixel_index(camera: PinholeCamera) -> np.ndarray:
    shape = (camera.height, camera.width)
    if shape not in _index_cache:
        _index_cache[shape] = np.arange(shape[0] * shape[1], dtype=np.int32).reshape(shape)
    return _index_cache[shape]


def _intersect(x, y, d2, centre, axis, half_length, radius) -> np.ndarray:
    """Planar depth of each ray's first hit with one finite cylinder (rays (x, y, 1)); inf on a miss.

    With w the optical centre relative to the cylinder centre and a the unit axis, the side
    surface is |w_perp + t d_perp|^2 = r^2; the caps are the planes w.a + t d.a = +-h.
    """
    w = -centre
    wa = float(w @ axis)
    w_perp = w - wa * axis
    f32 = np.float32
    da = x * f32(axis[0]) + y * f32(axis[1]) + f32(axis[2])
    dw = x * f32(w_perp[0]) + y * f32(w_perp[1]) + f32(w_perp[2])   # d_perp . w_perp
    a = d2 - da * da
    c = f32(float(w_perp @ w_perp) - radius * radius)
    disc = dw * dw - a * c                                             # quarter discriminant
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (-dw - np.sqrt(np.maximum(disc, 0))) / a
        s = f32(wa) + t * da
        hit = np.where((disc >= 0) & (t > _NEAR) & (np.abs(s) <= half_length), t, np.inf)
        for end in (-half_length, half_length):
            t_cap = (f32(end - wa)) / da
            radial2 = c + f32(radius * radius) + f32(2.0) * t_cap * dw + t_cap * t_cap * a
            ok = (t_cap > _NEAR) & (radial2 <= f32(radius * radius)) & (t_cap < hit)
            hit = np.where(ok, t_cap, hit)
    return hit


def render_depth(camera: PinholeCamera, position, rotation, cylinders: Cylinders | None = None, *,
                 ground: bool = True, background: float = float("nan"),
                 return_labels: bool = False):
    """Render planar depth (metres, float32, H x W) of cylinders and optionally the ground z = 0.

    position, rotation: the optical frame (z forward, x right, y down) in the base frame;
    rotation's columns are the optical axes in base coordinates. Pixels that see nothing hold
    `background`. With return_labels, also returns an int32 image of the cylinder index seen at
    each pixel (-1 for ground or background).
    """
    position = np.asarray(position, dtype=float).reshape(3)
    rotation = np.asarray(rotation, dtype=float).reshape(3, 3)
    x, y, d2 = _rays(camera)
    depth = np.full(camera.width * camera.height, np.inf, dtype=np.float32)
    labels = np.full(depth.shape, -1, dtype=np.int32) if return_labels else None

    if ground:
        dir_z = x * np.float32(rotation[2, 0]) + y * np.float32(rotation[2, 1]) + np.float32(rotation[2, 2])
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.float32(-position[2]) / dir_z
        depth = np.where((dir_z < 0) & (t > _NEAR), t, depth).astype(np.float32)

    if cylinders is not None and len(cylinders):
        # base -> optical: p_cam = R^T (p - position)
        centres = (cylinders.centres - position) @ rotation
        axes = cylinders.axes @ rotation
        for i in range(len(cylinders)):
            half, radius = cylinders.lengths[i] / 2.0, cylinders.diameters[i] / 2.0
            idx = _footprint(camera, centres[i], axes[i], half, radius)
            if idx is None or idx.size == 0:
                continue
            t = _intersect(x[idx], y[idx], d2[idx], centres[i], axes[i], half, radius)
            closer = t < depth[idx]
            depth[idx[closer]] = t[closer]
            if labels is not None:
                labels[idx[closer]] = i

    depth = np.where(np.isfinite(depth), depth, np.float32(background)).astype(np.float32)
    depth = depth.reshape(camera.height, camera.width)
    if labels is not None:
        return depth, labels.reshape(camera.height, camera.width)
    return depth
