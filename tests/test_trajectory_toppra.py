"""The time-optimal parameterisation (services/trajectory/timing.time_path_optimal, toppra): within
every limit along the whole trajectory, through the waypoints without stopping, faster than the
rest-to-rest ruckig timing on the same path, and back to that timing where the spline would leave
the collision-free space."""
from __future__ import annotations

import numpy as np
import pytest

from services.trajectory.motions import MotionPlanner
from services.trajectory.settings import Settings
from services.trajectory.timing import OptimalPath, ShapedPath, TimedPath, time_path, time_path_optimal

PLANNER = MotionPlanner(Settings())
LIMITS = PLANNER.limits


def _path():
    """Home, above a pile, over the bunk: three poses the planner validated, as waypoints."""
    above = PLANNER.ik((4.0, 1.5, 1.5), 0.3, 0.0, "a")
    over = PLANNER.ik((1.0, -3.0, 2.6), 0.0, 0.0, "b")
    return np.stack([PLANNER.home_joints, above, over])


def test_the_optimal_trajectory_stays_within_every_limit_and_passes_its_waypoints():
    waypoints = _path()
    path = time_path_optimal(waypoints, LIMITS)
    assert isinstance(path, OptimalPath)
    times = np.linspace(0.0, path.duration, 2000)
    q, v, a = (np.array(x) for x in zip(*(path.sample(t) for t in times)))
    assert np.all(q >= LIMITS.lower - 1e-6) and np.all(q <= LIMITS.upper + 1e-6)
    assert np.all(np.abs(v) <= LIMITS.velocity * 1.02)
    assert np.all(np.abs(a) <= LIMITS.acceleration * 1.02)
    assert np.allclose(q[0], waypoints[0], atol=1e-6) and np.allclose(path.end, waypoints[-1])
    nearest = np.min(np.linalg.norm(q - waypoints[1], axis=1))
    assert nearest < 0.01                                      # through the middle waypoint ...
    middle = np.argmin(np.linalg.norm(q - waypoints[1], axis=1))
    assert np.linalg.norm(v[middle]) > 0.05                    # ... without stopping there
    assert np.allclose(path.sample(path.duration + 1.0)[1], 0.0)


def test_it_is_faster_than_rest_to_rest_on_the_same_path():
    waypoints = _path()
    assert time_path_optimal(waypoints, LIMITS).duration < 0.95 * time_path(waypoints, LIMITS).duration


def test_a_spline_that_leaves_the_free_space_falls_back_to_the_straight_path():
    waypoints = _path()
    straight = time_path(waypoints, LIMITS)
    checked = []

    def only_the_straight_lines(q):   # a collision model that takes nothing off the planned lines
        checked.append(q)
        return min(_distance_to_segment(q, a, b) for a, b in zip(waypoints[:-1], waypoints[1:])) < 1e-6

    path = time_path_optimal(waypoints, LIMITS, only_the_straight_lines)
    assert isinstance(path, TimedPath) and path.duration == pytest.approx(straight.duration)
    assert checked   # it did look


def _distance_to_segment(q, a, b):
    t = np.clip(np.dot(q - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
    return float(np.linalg.norm(q - (a + t * (b - a))))


def _timing(path):
    """The parameterisation under a path's anti-sway shaping."""
    return type(path.path if isinstance(path, ShapedPath) else path)


def test_the_planner_uses_it_only_when_told_and_keeps_the_gentle_moves():
    fast = MotionPlanner(Settings(parameterisation="toppra"))
    steps = fast.grasp(fast.home_joints, (4.0, 1.0, 0.3), 0.4)
    kinds = {s.phase: _timing(s.path) for s in steps if s.path is not None}
    assert kinds["creep"] is TimedPath and kinds["lift"] is TimedPath
    assert OptimalPath in kinds.values()
    assert all(_timing(s.path) in (TimedPath, type(None)) for s in PLANNER.grasp(PLANNER.home_joints, (4.0, 1.0, 0.3), 0.4))
    with pytest.raises(ValueError, match="parameterisation"):
        Settings(parameterisation="fast")
