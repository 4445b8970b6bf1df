"""Pinhole camera model in the ROS optical convention (z forward, x right, y down)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PinholeCamera:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float) -> "PinholeCamera":
        """Square pixels, principal point at the image centre, horizontal field of view given."""
        f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        return cls(width, height, f, f, (width - 1) / 2.0, (height - 1) / 2.0)

    @classmethod
    def from_k(cls, width: int, height: int, k) -> "PinholeCamera":
        """From a row-major 3x3 K (sensor_msgs/CameraInfo.k)."""
        k = np.asarray(k, dtype=float).reshape(9)
        return cls(int(width), int(height), float(k[0]), float(k[4]), float(k[2]), float(k[5]))

    @classmethod
    def from_camera_info(cls, info) -> "PinholeCamera":
        """From any object with CameraInfo's `width`, `height` and `k` fields."""
        return cls.from_k(info.width, info.height, info.k)

    @property
    def k(self) -> np.ndarray:
        """Row-major K, 9 float64 values, as CameraInfo.k holds it."""
        return np.array([self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0])

    @property
    def p(self) -> np.ndarray:
        """Row-major 3x4 projection P = [K | 0], 12 values, as CameraInfo.p holds it."""
        return np.array([self.fx, 0.0, self.cx, 0.0, 0.0, self.fy, self.cy, 0.0, 0.0, 0.0, 1.0, 0.0])

    def camera_info_fields(self) -> dict:
        """The CameraInfo fields this model fills (no distortion: rendered images are ideal)."""
        return {"width": self.width, "height": self.height, "distortion_model": "plumb_bob",
                "d": np.zeros(5), "k": self.k, "r": np.eye(3).reshape(9), "p": self.p}

    @property
    def hfov_deg(self) -> float:
        return math.degrees(2.0 * math.atan(self.width / 2.0 / self.fx))

    def project(self, points) -> np.ndarray:
        """(N, 3) optical-frame points -> (N, 2) pixel coordinates (u right, v down)."""
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        z = pts[:, 2]
        return np.stack([self.fx * pts[:, 0] / z + self.cx, self.fy * pts[:, 1] / z + self.cy], axis=1)

    def deproject(self, u, v, depth) -> np.ndarray:
        """Pixel coordinates and planar depth (broadcastable) -> (..., 3) optical-frame points."""
        u, v, z = np.broadcast_arrays(np.asarray(u, float), np.asarray(v, float), np.asarray(depth, float))
        return np.stack([(u - self.cx) / self.fx * z, (v - self.cy) / self.fy * z, z], axis=-1)

    def ray_grid(self) -> np.ndarray:
        """(H, W, 3) ray directions of every pixel centre, scaled so that z = 1 (planar depth)."""
        u, v = np.meshgrid(np.arange(self.width, dtype=float), np.arange(self.height, dtype=float))
        return self.deproject(u, v, 1.0)


def d435_depth(width: int = 300, height: int = 300) -> PinholeCamera:
    """Intel RealSense D435 depth optics: horizontal FOV about 87 degrees, square pixels.

    The real sensor is 16:9 (87 x 58 degrees); a square crop keeps the 87-degree horizontal FOV,
    which is what the virtual grasp-planning camera of the thesis (3.3) uses.
    """
    return PinholeCamera.from_fov(width, height, 87.0)


def zed2i(width: int = 1280, height: int = 720) -> PinholeCamera:
    """Stereolabs ZED 2i (2.1 mm lens): horizontal FOV about 110 degrees (datasheet), square pixels."""
    return PinholeCamera.from_fov(width, height, 110.0)
