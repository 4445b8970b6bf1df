"""From instance masks to characterised logs in the crane base frame.

mask pieces -> cylinder fit of each piece -> join the pieces of one log that an occluder split
(collinear, same radius, the gap between them hidden) -> collect every above-ground point on each
fitted surface -> final fit -> plausibility -> which ends were seen, visible fraction, confidence.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Callable

import cv2
import numpy as np

from cameras import quaternion_from_rotation, rotation_from_rpy
from cameras.stereo import StereoModel
from models.segmentation.instances import NOT_LOG
from schemas import codec, frames

from .cloud import Frame, _rays
from .cylinder import CylinderFit, fit_circle, fit_cylinder, tait_bryan
from .masks import MaskSource, height_above_ground
from .settings import Settings



@dataclass(frozen=True)
class LogEstimate:
    fit: CylinderFit
    ends_seen: tuple[bool, bool]
    visible_fraction: float
    confidence: float

    @property
    def centre(self) -> np.ndarray:
        return self.fit.centre

    @property
    def length(self) -> float:
        return self.fit.length

    @property
    def diameter(self) -> float:
        return 2.0 * self.fit.radius

    @property
    def rpy(self) -> tuple[float, float, float]:
        return tait_bryan(self.fit.axis)


def depth_sigma(frame: Frame, s: Settings, depth=None) -> np.ndarray:
    """The depth error's standard deviation (m) on the grid, or at the given depths: the stereo
    model's (cameras/stereo.py) for the camera perception is told of."""
    z = frame.grid_depth if depth is None else np.asarray(depth, dtype=np.float32)
    camera = StereoModel(baseline_m=s.stereo_baseline_m, disparity_sigma_px=s.disparity_sigma_px)
    return camera.depth_sigma(z, frame.camera.fx).astype(np.float32)


def candidate_pixels(frame: Frame, settings: Settings) -> np.ndarray:
    """Grid pixels with a return above the ground and below max_height: where logs can be; with a
    noisy depth camera, the height must stand noise_k sigma clear of the ground's noise."""
    height = height_above_ground(frame, settings.ground)
    floor = np.float32(settings.min_height)
    if settings.disparity_sigma_px > 0:
        # a depth error along the ray moves a point's height by the ray's base-frame z per metre
        ray_z = np.abs(_rays(frame.grid_camera) @ np.asarray(frame.camera_rotation, np.float32).T)[..., 2]
        floor = np.maximum(floor, settings.noise_k * depth_sigma(frame, settings) * ray_z)
    with np.errstate(invalid="ignore"):
        return frame.valid & (height > floor) & (height < settings.max_height)


def in_range_pixels(frame: Frame, settings: Settings) -> np.ndarray:
    """Grid pixels with a return below max_height, whatever their height above the ground."""
    height = height_above_ground(frame, settings.ground)
    with np.errstate(invalid="ignore"):
        return frame.valid & (height < settings.max_height)


def tolerance(frame: Frame, s: Settings, points: np.ndarray) -> float:
    """How far (m) a surface point may lie from its fitted log: inlier_tolerance, or noise_k depth
    sigmas at these points' median depth with a noisy camera."""
    if s.disparity_sigma_px <= 0 or len(points) == 0:
        return s.inlier_tolerance
    z = float(np.nanmedian(frame.to_optical(points)[:, 2])) if np.isfinite(points).all(axis=1).any() else 0.0
    return max(s.inlier_tolerance, s.noise_k * float(depth_sigma(frame, s, z)))


def _pieces(labels: np.ndarray, candidate: np.ndarray) -> list[np.ndarray]:
    """Flat grid indices of each label's candidate pixels."""
    flat = np.where(candidate, labels, -1).ravel()
    order = np.argsort(flat, kind="stable")
    sorted_labels = flat[order]
    start = np.searchsorted(sorted_labels, 0)
    if start == len(sorted_labels):
        return []
    values, first = np.unique(sorted_labels[start:], return_index=True)
    bounds = list(first + start) + [len(sorted_labels)]
    return [order[bounds[i]:bounds[i + 1]] for i in range(len(values))]


def _top_line(fit: CylinderFit, frame: Frame, t: np.ndarray) -> np.ndarray:
    """Points at axial positions t on the surface line nearest the camera (the line whose tangent
    plane faces it): the log itself can never hide them, whichever end faces the camera."""
    v = np.asarray(frame.camera_position, dtype=float) - fit.centre
    v = v - (v @ fit.axis) * fit.axis
    up = v / max(float(np.linalg.norm(v)), 1e-9)
    return fit.centre + np.outer(t, fit.axis) + fit.radius * up


def _seen_through(frame: Frame, fit: CylinderFit, t: np.ndarray, margin: float) -> np.ndarray:
    """Whether the camera sees past the top-line point at each t: then the log is not there
    (were it there, that point would be on its surface)."""
    predicted, measured, inside = frame.lookup(_top_line(fit, frame, t))
    with np.errstate(invalid="ignore"):
        return inside & np.isfinite(measured) & (measured > predicted + margin)


def _same_log(a: CylinderFit, b: CylinderFit, frame: Frame, s: Settings) -> bool:
    """Two fitted pieces are one log split by an occluder (or by a false cut)."""
    if abs(float(a.axis @ b.axis)) < math.cos(math.radians(s.merge_angle_deg)):
        return False
    r = max(a.radius, b.radius)
    if abs(a.radius - b.radius) > s.merge_radius_ratio * r:
        return False
    for p, q in ((a, b), (b, a)):   # each centre lies on the other's axis line
        rel = q.centre - p.centre
        if np.linalg.norm(rel - (rel @ p.axis) * p.axis) > 0.5 * r + 0.03:
            return False
    tb = a.axial_position(np.array(b.ends))
    lo, hi = float(tb.min()), float(tb.max())
    gap_start, gap_end = (a.t_max, lo) if lo > 0 else (hi, a.t_min)
    gap = gap_end - gap_start
    if gap > s.merge_max_gap:
        return False
    if gap <= 0.02:
        return True   # overlapping or touching pieces of one surface
    t = np.linspace(gap_start + 0.02, gap_end - 0.02, max(3, int(gap / 0.05)))
    # where the gap is not seen through, the log may go on under the occluder
    return _seen_through(frame, a, t, s.visibility_margin).mean() < 0.3


def merge_fragments(groups: list[np.ndarray], fits: list[CylinderFit], frame: Frame,
                    s: Settings, points: np.ndarray) -> tuple[list[np.ndarray], list[CylinderFit]]:
    """Join pieces that are one log; refit each joined group."""
    groups, fits = list(groups), list(fits)
    merged = True
    while merged:
        merged = False
        for i in range(len(fits)):
            for j in range(i + 1, len(fits)):
                if _same_log(fits[i], fits[j], frame, s):
                    joined = np.concatenate([groups[i], groups[j]])
                    fit = fit_cylinder(points[joined], inlier_tolerance=tolerance(frame, s, points[joined]))
                    if fit is None:
                        continue
                    groups[i], fits[i] = joined, fit
                    del groups[j], fits[j]
                    merged = True
                    break
            if merged:
                break
    return groups, fits


def collect_surface(fits: list[CylinderFit], candidate_idx: np.ndarray, points: np.ndarray,
                    tolerances: list[float], end_margin: float) -> list[np.ndarray]:
    """Every candidate point within `tolerance` of a fitted surface (and near its extent) goes to
    the nearest such surface: this takes back the pixels cut at edges and folds."""
    pts = points[candidate_idx]
    best = np.full(len(pts), np.inf)
    owner = np.full(len(pts), -1)
    for i, fit in enumerate(fits):
        lo, hi = fit.ends
        box_lo = np.minimum(lo, hi) - fit.radius - end_margin
        box_hi = np.maximum(lo, hi) + fit.radius + end_margin
        near = np.flatnonzero(np.all((pts >= box_lo) & (pts <= box_hi), axis=1))
        if len(near) == 0:
            continue
        sub = pts[near]
        radial = np.abs(fit.radial_distance(sub))
        t = fit.axial_position(sub)
        take = ((radial <= tolerances[i]) & (t >= fit.t_min - end_margin) & (t <= fit.t_max + end_margin)
                & (radial < best[near]))
        best[near[take]] = radial[take]
        owner[near[take]] = i
    return [candidate_idx[owner == i] for i in range(len(fits))]


def plausible(fit: CylinderFit, s: Settings, tol: float) -> bool:
    d = 2 * fit.radius
    return (s.min_diameter <= d <= s.max_diameter and fit.length >= s.min_length
            and fit.length >= 2.0 * d and rms_plausible(fit, s, tol))


def ends_seen(fit: CylinderFit, frame: Frame, s: Settings) -> tuple[bool, bool]:
    """Whether each end is a real end: just beyond it the camera sees past where the log would be.

    An end at the image border, in a depth hole or under an occluder is not seen: the log may go on.
    """
    seen = []
    for end, outward in ((fit.t_min, -1.0), (fit.t_max, 1.0)):
        t = end + outward * np.array([0.04, 0.08, 0.12])
        seen.append(bool(_seen_through(frame, fit, t, s.visibility_margin).sum() >= 2))
    return seen[0], seen[1]


def extended_to_assortment(fit: CylinderFit, seen: tuple[bool, bool], min_length: float) -> CylinderFit:
    """A fit shorter than the yard's shortest log, with an end not seen, lengthened to it past the
    hidden end (about its middle when neither end was seen): the log goes on under what hides it.
    Its middle, where a grasp balances it, moves by half the hidden length. A log with both ends
    seen is as short as it looks."""
    hidden = min_length - fit.length
    if hidden <= 0 or all(seen):
        return fit
    shift = 0.0 if not any(seen) else (0.5 * hidden if seen[0] else -0.5 * hidden)
    half = 0.5 * min_length
    return dataclasses.replace(fit, centre=fit.centre + shift * fit.axis, t_min=-half, t_max=half,
                               coverage=fit.coverage * fit.length / min_length)


def _ray_offsets(rays: np.ndarray, origin: np.ndarray, centre: np.ndarray, w: np.ndarray):
    """Each ray's closest approach to the axis line (centre + t w): its axial position t and its
    signed offset across the axis as the camera sees it; and that across direction."""
    d0 = origin - centre
    uw = rays @ w
    denom = np.maximum(1.0 - uw ** 2, 1e-6)
    t = (d0 @ w - uw * (rays @ d0)) / denom
    along_ray = (uw * (d0 @ w) - rays @ d0) / denom
    gap = origin + along_ray[:, None] * rays - (centre + t[:, None] * w)
    across = np.cross(w, d0)
    across /= max(float(np.linalg.norm(across)), 1e-9)
    return t, gap @ across, across


def _sight_shift(points: np.ndarray, centre: np.ndarray, w: np.ndarray, sight: np.ndarray, radius: float,
                 tolerance: float) -> float:
    """How far along `sight` the axis must move for the points to lie a radius from it: the shift
    with the least truncated squared residual (a grid search, 5 mm steps within 0.3 m)."""
    shifts = np.arange(-0.3, 0.3001, 0.005)
    rel = points - centre
    rel_perp = rel - np.outer(rel @ w, w)
    # |rel_perp - h sight| for every h: sight is perpendicular to w
    a = np.einsum("ij,ij->i", rel_perp, rel_perp)
    b = rel_perp @ sight
    dist = np.sqrt(np.maximum(a[None, :] - 2 * shifts[:, None] * b[None, :] + shifts[:, None] ** 2, 0.0))
    cost = np.minimum((dist - radius) ** 2, tolerance ** 2).sum(axis=1)
    return float(shifts[int(np.argmin(cost))])


def refined_by_rays(fit: CylinderFit, idx: np.ndarray, frame: Frame, points: np.ndarray,
                    tolerance: float) -> CylinderFit:
    """A log's radius, its place across the line of sight and its ends from the rays of its mask
    pixels, not from their depths (a stereo camera's depth error runs along the rays and is many
    times a pixel's footprint); depth sets the axis' direction and distance.

    A ray hits the log where it passes within a radius of the axis, so the mask's pixels pass it at
    offsets spread evenly over -r..r: each side's 90th percentile / 0.9 is its half width, their
    mean the radius, half their difference how far the axis lies off the mask's middle. A ray
    meets a log that ends at t_max when its stretch inside the infinite cylinder reaches below
    t_max (a cap's rays enter the side beyond the end), so the ends are where the mask's rays need
    them: the outermost 0.2 % (at least 2) trimmed, half a pixel's footprint added."""
    rays = _rays(frame.grid_camera).reshape(-1, 3)[idx] @ np.asarray(frame.camera_rotation, float).T
    rays /= np.linalg.norm(rays, axis=1)[:, None]
    origin = np.asarray(frame.camera_position, float)
    w, centre = fit.axis, fit.centre.copy()
    if len(idx) < 20:
        return fit
    surface = points[np.isfinite(points).all(axis=1)]
    for _ in range(3):
        # across the line of sight: centre the axis on the mask; the radius from its width
        t, offset, across = _ray_offsets(rays, origin, centre, w)
        left, right = -offset[offset < 0], offset[offset >= 0]
        if len(left) < 10 or len(right) < 10:
            return fit
        half = [float(np.percentile(x, 90)) / 0.9 for x in (left, right)]
        centre = centre + 0.5 * (half[1] - half[0]) * across
        radius = 0.5 * (half[0] + half[1])
        # along it: the depths, the radius held (a free radius trades off against the distance)
        sight = np.cross(across, w)
        centre = centre + _sight_shift(surface, centre, w, sight, radius, tolerance) * sight
    t, _, _ = _ray_offsets(rays, origin, centre, w)
    d0 = origin - centre
    uw = rays @ w
    a = rays - uw[:, None] * w
    b = d0 - (d0 @ w) * w
    aa, ab = np.einsum("ij,ij->i", a, a), a @ b
    disc = ab ** 2 - aa * (b @ b - radius ** 2)
    hit = (disc >= 0) & (aa > 1e-9)
    root = np.sqrt(np.where(hit, disc, 0.0))
    t_in = np.where(hit, d0 @ w + (-ab - root) / np.maximum(aa, 1e-9) * uw, t)
    t_out = np.where(hit, d0 @ w + (-ab + root) / np.maximum(aa, 1e-9) * uw, t)
    k = max(2, int(0.002 * len(t)))
    half_pixel = 0.5 * float(np.linalg.norm(d0)) / frame.grid_camera.fx
    lo = float(np.sort(np.maximum(t_in, t_out))[k]) - half_pixel
    hi = float(np.sort(np.minimum(t_in, t_out))[-1 - k]) + half_pixel
    mid = 0.5 * (lo + hi)
    return dataclasses.replace(fit, radius=radius, centre=centre + mid * w, t_min=lo - mid, t_max=hi - mid)


def estimate(fit: CylinderFit, frame: Frame, s: Settings) -> LogEstimate:
    seen = ends_seen(fit, frame, s)
    if s.min_log_length > 0:
        fit = extended_to_assortment(fit, seen, s.min_log_length)
    # The whole log is seen when both ends are; coverage tells how much of that extent had points.
    visible = fit.coverage
    quality = 1.0 / (1.0 + (fit.rms / s.rms_scale) ** 2)
    support = min(1.0, fit.n_points / s.full_support_points)
    confidence = visible * quality * support * (0.5 + 0.25 * sum(seen))
    return LogEstimate(fit=fit, ends_seen=seen, visible_fraction=float(visible),
                       confidence=float(np.clip(confidence, 0.0, 1.0)))


def split_side_by_side(points: np.ndarray, s: Settings) -> np.ndarray | None:
    """Where parallel logs side by side form one piece (the crease between them hidden or too
    shallow to cut): seen along their common axis they are two arcs. Try every cut across the
    axis (2 cm apart), fit a circle to each side, keep the cut whose two circles fit best; the
    boolean side of each point, or None when no cut gives two plausible, much better circles."""
    mean = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - mean, full_matrices=False)
    across = np.cross(vt[0], [0.0, 0.0, 1.0])
    if np.linalg.norm(across) < 1e-6:
        return None
    across /= np.linalg.norm(across)
    up = np.cross(across, vt[0])
    rel = points - mean
    section = np.column_stack([rel @ across, rel @ up])

    def circle_rms(xy):
        centre, r = fit_circle(xy)
        return r, float(np.sqrt(np.mean((np.linalg.norm(xy - centre, axis=1) - r) ** 2)))

    _, whole = circle_rms(section)
    best, best_cut = whole, None
    for cut in np.arange(section[:, 0].min() + 0.05, section[:, 0].max() - 0.05, 0.02):
        left = section[:, 0] < cut
        if left.sum() < 10 or (~left).sum() < 10:
            continue
        (r1, e1), (r2, e2) = circle_rms(section[left]), circle_rms(section[~left])
        if not all(s.min_diameter / 2 <= r <= s.max_log_diameter / 2 for r in (r1, r2)):
            continue
        err = math.sqrt((e1 ** 2 * left.sum() + e2 ** 2 * (~left).sum()) / len(section))
        if err < best:
            best, best_cut = err, cut
    if best_cut is None or best > 0.5 * whole:
        return None
    return section[:, 0] < best_cut


def fit_or_split(idx: np.ndarray, points: np.ndarray, s: Settings, frame: Frame, depth: int = 0):
    """[(pixel indices, fit)] of one mask piece: one cylinder, or, when one does not fit it
    (too thick, too rough), the pieces of a split between logs lying side by side."""
    if len(idx) < s.min_pixels:
        return []
    tol = tolerance(frame, s, points[idx])
    fit = fit_cylinder(points[idx], inlier_tolerance=tol)
    if fit is not None and plausible_shape(fit, s, tol):
        return [(idx, fit)]
    side = split_side_by_side(points[idx], s) if depth < 3 else None
    if side is None:
        return [(idx, fit)] if fit is not None and 2 * fit.radius <= s.max_diameter else []
    return (fit_or_split(idx[side], points, s, frame, depth + 1)
            + fit_or_split(idx[~side], points, s, frame, depth + 1))


def rms_plausible(fit: CylinderFit, s: Settings, tol: float) -> bool:
    """The surface is as smooth as a log's (the camera's noise allowed for: the inliers' RMS
    within half the tolerance)."""
    return fit.rms <= max(s.max_rms_fraction * fit.radius, 0.5 * tol if tol > s.inlier_tolerance else 0.0)


def split_by_lines(idx: np.ndarray, width: int, max_logs: int = 6, seed: int = 0) -> list[np.ndarray]:
    """A mask piece that is several straight logs (crossed, or one across another) as the pixels of
    each: RANSAC lines in the image, each taking the pixels within a log's half width of it (the
    piece's 95th-percentile distance to its edge, x 1.5), the best supported first."""
    rng = np.random.default_rng(seed)
    v, u = np.divmod(idx, width)
    top, left = v.min(), u.min()
    mask = np.zeros((v.max() - top + 3, u.max() - left + 3), np.uint8)
    mask[v - top + 1, u - left + 1] = 1
    inside = cv2.distanceTransform(mask, cv2.DIST_L2, 3)[v - top + 1, u - left + 1]
    band = 1.5 * max(float(np.percentile(inside, 95)), 1.0)
    xy = np.column_stack([u, v]).astype(float)
    left_over = np.arange(len(idx))
    lines = []
    while len(left_over) >= 30 and len(lines) < max_logs:
        pts = xy[left_over]
        best = None
        for _ in range(100):
            a, b = pts[rng.choice(len(pts), 2, replace=False)]
            d = b - a
            norm = float(np.hypot(*d))
            if norm < 2 * band:
                continue
            normal = np.array([-d[1], d[0]]) / norm
            near = np.abs((pts - a) @ normal) <= band
            if best is None or near.sum() > best.sum():
                best = near
        if best is None or best.sum() < 30:
            break
        lines.append(idx[left_over[best]])
        left_over = left_over[~best]
    return lines


def plausible_shape(fit: CylinderFit, s: Settings, tol: float) -> bool:
    """A fit that looks like one log (its extent may still be short: a piece of an occluded log)."""
    d = 2 * fit.radius
    return (s.min_diameter <= d <= s.max_log_diameter and rms_plausible(fit, s, tol)
            and fit.centre[2] >= -fit.radius / 2)


def detect_logs(frame: Frame, source: MaskSource, s: Settings,
                not_logs: Callable[[np.ndarray], np.ndarray] | None = None) -> list[LogEstimate]:
    """Every log found in one frame, in the base frame, nearest the camera first.

    not_logs: (N, 3) base-frame points -> (N,) bool, True for points known not to be logs (the
    crane's own body, see crane_body.py).
    """
    # A learned segmenter finds logs from their look and is given every return in range; the
    # geometric one only what stands clear of the ground.
    learned = source.learned
    candidate = in_range_pixels(frame, s) if learned else candidate_pixels(frame, s)
    if not_logs is not None:
        idx = np.flatnonzero(candidate.ravel())
        candidate.ravel()[idx[not_logs(frame.points.reshape(-1, 3)[idx])]] = False
    labels = source.segment(frame, candidate)
    if learned:   # the surface is collected from what the model calls log, not the ground around it
        candidate &= labels != NOT_LOG
    points = frame.points.reshape(-1, 3).astype(np.float64)
    groups, fits = [], []
    finite = np.isfinite(points).all(axis=1)
    for idx in _pieces(labels, candidate):
        idx = idx[finite[idx]]
        parts = fit_or_split(idx, points, s, frame)
        if learned and not parts:   # crossed logs the model made one instance: split it by lines
            parts = [part for line in split_by_lines(idx, frame.grid_camera.width)
                     for part in fit_or_split(line, points, s, frame)]
        for part, fit in parts:
            groups.append(part)
            fits.append(fit)
    groups, fits = merge_fragments(groups, fits, frame, s, points)
    candidate_idx = np.flatnonzero(candidate.ravel() & finite)
    final = []
    tolerances = [tolerance(frame, s, points[g]) for g in groups]
    for idx in collect_surface(fits, candidate_idx, points, tolerances, s.end_margin):
        tol = tolerance(frame, s, points[idx])
        fit = fit_cylinder(points[idx], inlier_tolerance=tol) if len(idx) >= s.min_pixels else None
        if fit is not None and learned:
            fit = refined_by_rays(fit, idx, frame, points[idx], tol)
        if fit is not None and plausible(fit, s, tol):
            final.append(estimate(fit, frame, s))
    cam = np.asarray(frame.camera_position, dtype=float)
    return sorted(final, key=lambda e: float(np.linalg.norm(e.centre - cam)))


def log_array_message(estimates: list[LogEstimate], header):
    """loader_msgs/LogArray of the estimates (header: the camera frame's stamp, base frame)."""
    Log = codec.msgtype("loader_msgs/msg/Log")
    logs = []
    for i, e in enumerate(estimates):
        roll, pitch, yaw = e.rpy
        q = quaternion_from_rotation(rotation_from_rpy(roll, pitch, yaw))
        logs.append(Log(id=i, pose=codec.pose(e.centre, q), roll=roll, pitch=pitch, yaw=yaw,
                        length=float(e.length), diameter=float(e.diameter),
                        confidence=e.confidence, visible_fraction=e.visible_fraction))
    out_header = codec.msgtype("std_msgs/msg/Header")(stamp=header.stamp, frame_id=frames.BASE)
    return codec.msgtype("loader_msgs/msg/LogArray")(header=out_header, logs=logs)
