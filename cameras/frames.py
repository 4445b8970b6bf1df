"""Rotations and camera placement in the crane base frame (x forward, z up)."""
from __future__ import annotations

import math

import numpy as np


def rotation_from_rpy(roll, pitch, yaw) -> np.ndarray:
    """XYZ Tait-Bryan (eq. 3.2): R = Rz(yaw) Ry(pitch) Rx(roll). Scalars -> (3,3); arrays -> (N,3,3)."""
    r, p, y = (np.asarray(a, dtype=float) for a in (roll, pitch, yaw))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rot = np.stack([
        np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], axis=-1),
        np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], axis=-1),
        np.stack([-sp, cp * sr, cp * cr], axis=-1),
    ], axis=-2)
    return rot


def rpy_from_rotation(rot) -> tuple[float, float, float]:
    """Inverse of rotation_from_rpy (pitch in [-pi/2, pi/2])."""
    rot = np.asarray(rot, dtype=float)
    pitch = math.asin(max(-1.0, min(1.0, -rot[2, 0])))
    roll = math.atan2(rot[2, 1], rot[2, 2])
    yaw = math.atan2(rot[1, 0], rot[0, 0])
    return roll, pitch, yaw


def rotation_from_quaternion(x: float, y: float, z: float, w: float) -> np.ndarray:
    """geometry_msgs/Quaternion order (x, y, z, w) -> 3x3 rotation; normalises the input."""
    q = np.array([x, y, z, w], dtype=float)
    n = np.linalg.norm(q)
    if not np.isfinite(n) or n < 1e-12:
        raise ValueError(f"quaternion {q.tolist()} has no rotation (zero or non-finite norm)")
    x, y, z, w = q / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def quaternion_from_rotation(rot) -> tuple[float, float, float, float]:
    """3x3 rotation -> (x, y, z, w) with w >= 0."""
    m = np.asarray(rot, dtype=float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x, y, z = 0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        w, x, y, z = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s
    if w < 0:
        x, y, z, w = -x, -y, -z, -w
    return float(x), float(y), float(z), float(w)


def look_down_pose(target, height: float, yaw: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """A nadir camera `height` metres above `target` (base frame), image x axis at `yaw`.

    Returns (position, rotation): rotation's columns are the optical x (image right), y (image
    down) and z (view direction, straight down) axes in the base frame. At yaw 0 image right is
    base +x and image down is base -y.
    """
    c, s = math.cos(yaw), math.sin(yaw)
    rotation = np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])
    position = np.asarray(target, dtype=float).reshape(3) + np.array([0.0, 0.0, height])
    return position, rotation
