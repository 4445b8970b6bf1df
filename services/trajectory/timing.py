"""Time parameterisation of joint paths: ruckig (jerk-limited, rest to rest at each waypoint), or
toppra (time-optimal under velocity and acceleration limits along a spline through the waypoints,
with no stop between them: `time_path_optimal`).

Each segment between waypoints is a one-dimensional ruckig trajectory of the path parameter
s in [0, 1] with q = a + s (b - a), limited by the tightest joint, so every joint starts and stops
together and the motion stays exactly on the straight joint-space line the planner validated.
(Ruckig's phase synchronisation falls back to time synchronisation here, which leaves the line
by centimetres.) The community ruckig ignores position limits: they are checked on
`position_extrema`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from ruckig import InputParameter, Result, Ruckig, Trajectory

from crane import description as desc

JOINTS = desc.ACTUATED_JOINTS


class TimingError(ValueError):
    """A path that cannot be timed inside the limits; the message says which joint and why."""


@dataclass(frozen=True)
class Limits:
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    @classmethod
    def from_tables(cls, velocity: dict, acceleration: dict, jerk: dict) -> "Limits":
        return cls(
            velocity=np.array([velocity[j] for j in JOINTS], float),
            acceleration=np.array([acceleration[j] for j in JOINTS], float),
            jerk=np.array([jerk[j] for j in JOINTS], float),
            lower=np.array([desc.JOINT_LIMITS[j][0] for j in JOINTS], float),
            upper=np.array([desc.JOINT_LIMITS[j][1] for j in JOINTS], float),
        )


@dataclass(frozen=True)
class Segment:
    start: np.ndarray
    delta: np.ndarray
    profile: Trajectory     # of the path parameter s, 0 -> 1

    @property
    def duration(self) -> float:
        return self.profile.duration

    def at_time(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        (s,), (ds,), (dds,) = self.profile.at_time(t)
        return self.start + s * self.delta, ds * self.delta, dds * self.delta


class TimedPath:
    """A chain of straight segments; sample(t) gives position, velocity, acceleration at t."""

    def __init__(self, segments: list[Segment], waypoints: np.ndarray):
        self.segments = segments
        self.waypoints = waypoints
        self.starts = np.concatenate([[0.0], np.cumsum([s.duration for s in segments])])
        self.duration = float(self.starts[-1])

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if not self.segments or t >= self.duration:
            end = self.waypoints[-1]
            return end.copy(), np.zeros_like(end), np.zeros_like(end)
        t = max(t, 0.0)
        i = int(np.searchsorted(self.starts, t, side="right")) - 1
        i = min(max(i, 0), len(self.segments) - 1)
        return self.segments[i].at_time(t - self.starts[i])

    @property
    def end(self) -> np.ndarray:
        return self.waypoints[-1].copy()


def _segment(otg: Ruckig, start: np.ndarray, goal: np.ndarray, limits: Limits) -> Segment:
    delta = goal - start
    moving = np.abs(delta) > 1e-12
    scale = np.abs(delta[moving])
    inp = InputParameter(1)
    inp.current_position, inp.target_position = [0.0], [1.0]
    inp.current_velocity, inp.target_velocity = [0.0], [0.0]
    inp.current_acceleration, inp.target_acceleration = [0.0], [0.0]
    inp.max_velocity = [float(np.min(limits.velocity[moving] / scale))]
    inp.max_acceleration = [float(np.min(limits.acceleration[moving] / scale))]
    inp.max_jerk = [float(np.min(limits.jerk[moving] / scale))]
    profile = Trajectory(1)
    result = otg.calculate(inp, profile)
    if result not in (Result.Working, Result.Finished):
        raise TimingError(f"ruckig could not time the segment {start} -> {goal}: {result}")
    (extrema,) = profile.position_extrema
    for j in range(len(JOINTS)):
        lo = start[j] + min(extrema.min * delta[j], extrema.max * delta[j])
        hi = start[j] + max(extrema.min * delta[j], extrema.max * delta[j])
        if lo < limits.lower[j] - 1e-9 or hi > limits.upper[j] + 1e-9:
            raise TimingError(f"{JOINTS[j]} would reach [{lo:.4f}, {hi:.4f}], outside "
                              f"Table 4.2 [{limits.lower[j]}, {limits.upper[j]}]")
    return Segment(start, delta, profile)


def _checked(waypoints, limits: Limits) -> np.ndarray:
    points = np.asarray(waypoints, dtype=float)
    if points.ndim != 2 or points.shape[1] != len(JOINTS) or len(points) == 0:
        raise TimingError(f"waypoints must be (N, {len(JOINTS)}), got {points.shape}")
    if not np.all(np.isfinite(points)):
        raise TimingError("waypoints must be finite")
    outside = (points < limits.lower - 1e-9) | (points > limits.upper + 1e-9)
    if outside.any():
        i, j = map(int, np.argwhere(outside)[0])
        raise TimingError(f"waypoint {i}: {JOINTS[j]} = {points[i, j]:.4f} outside Table 4.2 "
                          f"[{limits.lower[j]}, {limits.upper[j]}]")
    return points


def time_path(waypoints, limits: Limits) -> TimedPath:
    """Time a joint path (N, 5) in ACTUATED_JOINTS order, stopping at every waypoint."""
    points = _checked(waypoints, limits)
    otg = Ruckig(1)
    segments = [_segment(otg, a, b, limits) for a, b in zip(points[:-1], points[1:])
                if np.max(np.abs(b - a)) > 1e-9]
    return TimedPath(segments, points)


class OptimalPath:
    """A toppra trajectory: sample(t) gives position, velocity, acceleration at t (same interface
    as TimedPath; the waypoints are those it passes through)."""

    def __init__(self, trajectory, waypoints: np.ndarray):
        self._trajectory = trajectory
        self.waypoints = waypoints
        self.duration = float(trajectory.duration)

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if t >= self.duration:
            end = self.waypoints[-1]
            return end.copy(), np.zeros_like(end), np.zeros_like(end)
        t = max(t, 0.0)
        return (np.asarray(self._trajectory(t), float), np.asarray(self._trajectory(t, 1), float),
                np.asarray(self._trajectory(t, 2), float))

    @property
    def end(self) -> np.ndarray:
        return self.waypoints[-1].copy()


def time_path_optimal(waypoints, limits: Limits, is_valid=None, check_dt: float = 0.02,
                      gridpoints: int = 200) -> TimedPath | OptimalPath:
    """Time-optimal under the velocity and acceleration limits (toppra, rest to rest at the ends
    only) along a cubic spline through the waypoints, parameterised by their joint-space distance
    in seconds at full speed. The spline leaves the straight lines between waypoints, so every
    check_dt of the result is checked against Table 4.2 and `is_valid` (the collision model);
    where it fails the ruckig path (straight, stopping at each waypoint) is returned instead. No
    jerk limit: the executor streams it as it is."""
    import toppra as ta
    import toppra.algorithm as algo
    import toppra.constraint as constraint

    points = _checked(waypoints, limits)
    keep = np.concatenate([[True], np.max(np.abs(np.diff(points, axis=0)), axis=1) > 1e-9])
    points = points[keep]
    if len(points) < 2:
        return time_path(points, limits)
    steps = np.max(np.abs(np.diff(points, axis=0)) / limits.velocity, axis=1)
    ss = np.concatenate([[0.0], np.cumsum(steps)])
    path = ta.SplineInterpolator(ss, points, bc_type="natural")
    problem = algo.TOPPRA(
        [constraint.JointVelocityConstraint(np.stack([-limits.velocity, limits.velocity], axis=1)),
         constraint.JointAccelerationConstraint(np.stack([-limits.acceleration, limits.acceleration], axis=1))],
        path, gridpoints=np.linspace(0.0, ss[-1], gridpoints), parametrizer="ParametrizeConstAccel")
    trajectory = problem.compute_trajectory(0.0, 0.0)
    if trajectory is None:
        return time_path(points, limits)
    out = OptimalPath(trajectory, points)
    for t in np.append(np.arange(0.0, out.duration, check_dt), out.duration):
        q = out.sample(float(t))[0] if t < out.duration else out.end
        if np.any(q < limits.lower - 1e-6) or np.any(q > limits.upper + 1e-6) or (
                is_valid is not None and not is_valid(q)):
            return time_path(points, limits)
    return out


@dataclass(frozen=True)
class Shaper:
    """An input shaper: the move is replayed as the sum of copies delayed by `delays` (s) and
    weighted by `weights` (summing to 1). Tuned to the grapple's pendulum, the copies' swings
    cancel: what the move leaves of it is gone as the last copy ends (Singer and Seering 1990)."""
    delays: tuple[float, ...]
    weights: tuple[float, ...]

    @classmethod
    def for_pendulum(cls, kind: str, period_s: float, damping: float) -> "Shaper | None":
        """"zv" (two impulses half a damped period apart: at most 10 % of the unshaped residual
        swing for a period off by up to 6 %) or "zvd" (three over a whole period: up to 20 %),
        for a pendulum of undamped `period_s` and damping ratio `damping`; None for "none"."""
        if kind == "none":
            return None
        if kind not in ("zv", "zvd"):
            raise ValueError(f"shaper must be 'none', 'zv' or 'zvd', got {kind!r}")
        if not (period_s > 0 and 0 <= damping < 1):
            raise ValueError(f"need period_s > 0 and 0 <= damping < 1, got {period_s}, {damping}")
        k = math.exp(-damping * math.pi / math.sqrt(1.0 - damping ** 2))
        half = 0.5 * period_s / math.sqrt(1.0 - damping ** 2)
        if kind == "zv":
            return cls((0.0, half), (1.0 / (1.0 + k), k / (1.0 + k)))
        d = (1.0 + k) ** 2
        return cls((0.0, half, 2.0 * half), (1.0 / d, 2.0 * k / d, k * k / d))


class ShapedPath:
    """`path` convolved with a Shaper: each sample is the weighted sum of the path's samples at
    t minus each delay (the start before it begins, the end after it ends). The weights are
    positive and sum to 1, so every sample is a convex combination of the path's: velocity,
    acceleration and jerk stay within the path's limits and the position within Table 4.2; only
    the collision check of the blend is left to the caller (corners are cut)."""

    def __init__(self, path, shaper: Shaper):
        self.path = path
        self.shaper = shaper
        self.waypoints = path.waypoints
        self.duration = float(path.duration + shaper.delays[-1])

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        parts = [self.path.sample(t - d) for d in self.shaper.delays]
        return tuple(sum(w * part[i] for w, part in zip(self.shaper.weights, parts)) for i in range(3))

    @property
    def end(self) -> np.ndarray:
        return self.path.end


def shaped(path, shaper: Shaper | None, is_valid=None, check_dt: float = 0.05):
    """`path` shaped by `shaper`, when every check_dt of the blend passes `is_valid` (the
    collision model); else, or without a shaper, the path itself."""
    if shaper is None or path.duration <= 0:
        return path
    out = ShapedPath(path, shaper)
    if is_valid is not None:
        for t in np.arange(0.0, out.duration, check_dt):
            if not is_valid(out.sample(float(t))[0]):
                return path
    return out


def joint_trajectory_points(path: TimedPath, dt: float) -> list[tuple[float, np.ndarray, np.ndarray]]:
    """(time, position, velocity) every dt to the end, for the planned_trajectory message."""
    times = np.arange(0.0, path.duration, dt).tolist() + [path.duration]
    return [(t, *path.sample(t)[:2]) for t in times]
