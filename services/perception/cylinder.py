"""Fitting a finite cylinder to the visible surface points of one log.

A camera sees at most the upper half of a log, so the radius cannot come from the width of the
point cloud: the axis comes from PCA, the cross-section from a least-squares circle fit in the
plane perpendicular to it, and all five parameters (axis point, axis direction, radius) are then
refined together by a robust geometric least-squares fit of the distance to the axis.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares


@dataclass(frozen=True)
class CylinderFit:
    centre: np.ndarray    # (3,) middle of the observed extent, on the axis
    axis: np.ndarray      # (3,) unit vector along the length, x >= 0 (yaw within +-pi/2)
    radius: float
    t_min: float          # observed extent along the axis, relative to centre (t_min = -t_max)
    t_max: float
    rms: float            # RMS of the radial residuals of the inliers, metres
    inlier_fraction: float
    n_points: int
    coverage: float       # fraction of the extent's 5 cm slices that hold points

    @property
    def length(self) -> float:
        return self.t_max - self.t_min

    @property
    def ends(self) -> tuple[np.ndarray, np.ndarray]:
        return self.centre + self.t_min * self.axis, self.centre + self.t_max * self.axis

    def radial_distance(self, points: np.ndarray) -> np.ndarray:
        """Distance of each (N, 3) point from the cylinder's surface (signed: inside < 0)."""
        rel = np.asarray(points, dtype=float) - self.centre
        along = rel @ self.axis
        perp = rel - along[:, None] * self.axis
        return np.linalg.norm(perp, axis=1) - self.radius

    def axial_position(self, points: np.ndarray) -> np.ndarray:
        return (np.asarray(points, dtype=float) - self.centre) @ self.axis


def _basis(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.array([0.0, 0.0, 1.0]) if abs(axis[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    b1 = np.cross(axis, helper)
    b1 /= np.linalg.norm(b1)
    return b1, np.cross(axis, b1)


def fit_circle(xy: np.ndarray) -> tuple[np.ndarray, float]:
    """Algebraic (Kasa) least-squares circle through (N, 2) points: centre, radius."""
    x, y = xy[:, 0], xy[:, 1]
    a = np.column_stack([x, y, np.ones_like(x)])
    b = x * x + y * y
    sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    cx, cy = sol[0] / 2, sol[1] / 2
    r2 = sol[2] + cx * cx + cy * cy
    return np.array([cx, cy]), math.sqrt(max(r2, 1e-12))


def _coverage(t: np.ndarray, t_min: float, t_max: float, slice_m: float = 0.05) -> float:
    n = max(1, int(math.ceil((t_max - t_min) / slice_m)))
    idx = np.clip(((t - t_min) / (t_max - t_min + 1e-9) * n).astype(int), 0, n - 1)
    return float(len(np.unique(idx)) / n)


def fit_cylinder(points: np.ndarray, *, max_points: int = 800, inlier_tolerance: float = 0.02,
                 seed: int = 0, radius_hint: tuple[float, float] = (0.03, 0.4),
                 end_zone: float = 0.15) -> CylinderFit | None:
    """Fit one cylinder to (N, 3) surface points; None when there are too few points to fit.

    inlier_tolerance: radial distance (m) within which a point counts as on the surface.
    radius_hint: plausible radii; the circle fit is started inside this range.
    end_zone: this much (m, at most 15 % of the extent) at each end is left out of the radius and
    axis fit, where the end caps are; the extent is measured on every point.
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) < 20:
        return None
    rng = np.random.default_rng(seed)
    sample = pts if len(pts) <= max_points else pts[rng.choice(len(pts), max_points, replace=False)]

    mean = sample.mean(axis=0)
    _, _, vt = np.linalg.svd(sample - mean, full_matrices=False)
    axis0 = vt[0]
    # End caps are not on the side surface: fit the radius to the middle of the extent only.
    t0 = (sample - mean) @ axis0
    lo0, hi0 = np.percentile(t0, [1, 99])
    margin = min(end_zone, 0.15 * (hi0 - lo0))
    sample = sample[(t0 > lo0 + margin) & (t0 < hi0 - margin)]
    if len(sample) < 10:
        return None
    b1, b2 = _basis(axis0)
    rel = sample - mean
    centre2, r0 = fit_circle(np.column_stack([rel @ b1, rel @ b2]))
    if not radius_hint[0] <= r0 <= radius_hint[1]:
        # A near-flat patch fits a huge circle: start from a plausible radius under the patch.
        r0 = float(np.clip(r0, *radius_hint))
        normal = vt[2] if vt[2][2] > 0 else -vt[2]   # the patch faces up-ish toward the camera
        p = mean - r0 * normal
        centre2 = np.array([(p - mean) @ b1, (p - mean) @ b2])

    def geometry(params):
        u, v, alpha, beta, r = params
        w = axis0 + alpha * b1 + beta * b2
        w_norm = float(np.linalg.norm(w))
        direction = w / w_norm
        d = sample - (mean + u * b1 + v * b2)
        along = d @ direction
        perp = d - along[:, None] * direction
        rho = np.sqrt(np.einsum("ij,ij->i", perp, perp))
        return rho, perp, along, w_norm, r

    def residuals(params):
        rho, *_, r = geometry(params)
        return rho - r

    def jacobian(params):
        # d rho / d origin = -e, d rho / d direction = -(d . a) e, e = perp / rho (perpendicular to a)
        rho, perp, along, w_norm, _ = geometry(params)
        e = perp / np.maximum(rho, 1e-12)[:, None]
        e1, e2 = e @ b1, e @ b2
        return np.column_stack([-e1, -e2, -along * e1 / w_norm, -along * e2 / w_norm,
                                -np.ones_like(rho)])

    start = np.array([centre2[0], centre2[1], 0.0, 0.0, r0])
    result = least_squares(residuals, start, jac=jacobian, loss="cauchy", f_scale=inlier_tolerance / 4,
                           x_scale=np.array([0.05, 0.05, 0.02, 0.02, 0.05]), max_nfev=40)
    u, v, alpha, beta, radius = result.x
    radius = abs(float(radius))
    axis = axis0 + alpha * b1 + beta * b2
    axis /= np.linalg.norm(axis)
    if axis[0] < 0 or (axis[0] == 0 and axis[1] < 0):
        axis = -axis
    origin = mean + u * b1 + v * b2

    rel = pts - origin
    t = rel @ axis
    radial = np.linalg.norm(rel - t[:, None] * axis, axis=1) - radius
    inliers = np.abs(radial) <= inlier_tolerance
    if inliers.sum() < 10:
        return None
    t_in = t[inliers]
    # A few stray points must not stretch the extent: trim the outermost 0.2 % (at least 2 points).
    t_sorted = np.sort(t_in)
    k = max(2, int(0.002 * len(t_sorted))) if len(t_sorted) > 20 else 0
    lo, hi = float(t_sorted[k]), float(t_sorted[-1 - k])
    mid = 0.5 * (lo + hi)
    return CylinderFit(
        centre=origin + mid * axis, axis=axis, radius=radius, t_min=lo - mid, t_max=hi - mid,
        rms=float(np.sqrt(np.mean(radial[inliers] ** 2))), inlier_fraction=float(inliers.mean()),
        n_points=int(inliers.sum()), coverage=_coverage(t_in, lo, hi),
    )


def tait_bryan(axis: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) of a log whose x axis is `axis` (eq. 3.2; roll 0: a cylinder is symmetric)."""
    ax = np.asarray(axis, dtype=float)
    ax = ax / np.linalg.norm(ax)
    yaw = math.atan2(ax[1], ax[0])
    pitch = math.asin(max(-1.0, min(1.0, -ax[2])))
    return 0.0, pitch, yaw
