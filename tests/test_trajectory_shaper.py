"""The anti-sway input shaper (services/trajectory/timing.Shaper, ShapedPath, shaped): a damped
pendulum hung from the moving joint swings on after an unshaped move and hardly at all after the
shaped one, even with its period misjudged; the shaped move keeps the path's limits and ends;
a blend that cuts into an obstacle falls back to the path; settings refuse what is not a shaper."""
from __future__ import annotations

import math

import numpy as np
import pytest

from services.trajectory.motions import MotionPlanner
from services.trajectory.settings import Settings
from services.trajectory.timing import Shaper, ShapedPath, shaped, time_path

PLANNER = MotionPlanner(Settings(swing_shaper="none"))
LIMITS = PLANNER.limits


def _slew_move(delta: float = 1.0):
    start = PLANNER.home_joints.copy()
    goal = start.copy()
    goal[0] += delta
    return time_path(np.stack([start, goal]), LIMITS)


def residual_swing(path, period_s: float, damping: float, arm_m: float = 4.0) -> float:
    """Largest swing (rad) after the move of a pendulum of `period_s` and `damping` hung `arm_m`
    out on the slewing joint: theta'' + 2 z w theta' + w^2 theta = -arm * slew'' / L."""
    w = 2 * math.pi / period_s
    length = 9.81 / w ** 2
    dt, theta, rate, after = 0.002, 0.0, 0.0, 0.0
    for t in np.arange(0.0, path.duration + 3 * period_s, dt):
        accel = path.sample(float(t))[2][0] * arm_m
        rate += dt * (-2 * damping * w * rate - w * w * theta - accel / length)
        theta += dt * rate
        if t >= path.duration:
            after = max(after, abs(theta))
    return after


@pytest.mark.parametrize("kind, misjudged, kept", [("zv", 1.0, 0.05), ("zvd", 1.0, 0.05), ("zvd", 1.15, 0.2)])
def test_a_shaped_move_leaves_a_fraction_of_the_swing(kind, misjudged, kept):
    period, damping = 2.4, 0.15
    move = _slew_move()
    unshaped = residual_swing(move, period, damping)
    shaper = Shaper.for_pendulum(kind, period / misjudged, damping)
    assert sum(shaper.weights) == pytest.approx(1.0) and all(w > 0 for w in shaper.weights)
    assert residual_swing(ShapedPath(move, shaper), period, damping) < kept * unshaped
    assert unshaped > math.radians(1.0)   # the unshaped move does swing it


def test_the_shaped_move_keeps_the_limits_and_its_ends():
    move = _slew_move(1.5)
    shaper = Shaper.for_pendulum("zvd", 2.4, 0.15)
    out = ShapedPath(move, shaper)
    assert out.duration == pytest.approx(move.duration + shaper.delays[-1])
    assert shaper.delays[-1] == pytest.approx(2.4 / math.sqrt(1 - 0.15 ** 2))
    q, v, a = (np.array(x) for x in zip(*(out.sample(t) for t in np.linspace(0, out.duration, 1500))))
    assert np.all(np.abs(v) <= LIMITS.velocity + 1e-9) and np.all(np.abs(a) <= LIMITS.acceleration + 1e-9)
    assert np.allclose(q[0], move.sample(0.0)[0]) and np.allclose(q[-1], move.end)
    assert np.allclose(out.end, move.end)


def test_a_blend_in_collision_falls_back_to_the_path():
    move = _slew_move()
    shaper = Shaper.for_pendulum("zv", 2.0, 0.1)
    assert isinstance(shaped(move, shaper, lambda q: True), ShapedPath)
    assert shaped(move, shaper, lambda q: False) is move
    assert shaped(move, None) is move


def test_free_moves_are_shaped_when_asked_and_not_by_default():
    shaping = MotionPlanner(Settings(swing_shaper="zvd"))
    goal = shaping.look_pose(1.0)
    assert isinstance(shaping.free_path(shaping.home_joints, goal, shaping.free, "look"), ShapedPath)
    default = MotionPlanner(Settings())
    assert not isinstance(default.free_path(default.home_joints, goal, default.free, "look"), ShapedPath)


@pytest.mark.parametrize("bad", [{"swing_shaper": "smooth"}, {"swing_period_s": 0.0},
                                 {"swing_damping_loaded": 1.0}, {"swing_damping": -0.1}])
def test_settings_refuse_what_is_not_a_shaper(bad):
    with pytest.raises(ValueError, match="swing"):
        Settings(**bad)


def tip_residual_swing(planner, path, period_s: float = 2.4, damping: float = 0.15, dt: float = 0.004) -> float:
    """Largest swing (rad) after the move of a pendulum of `period_s` hung from the grasp centre,
    driven by its horizontal acceleration (both axes, small angles)."""
    w = 2 * math.pi / period_s
    length = 9.81 / w ** 2
    times = np.arange(0.0, path.duration + 3 * period_s, dt)
    xy = np.array([planner.centre(path.sample(float(t))[0] if t < path.duration else path.end)[:2] for t in times])
    accel = np.gradient(np.gradient(xy, dt, axis=0), dt, axis=0)
    theta, rate, after = np.zeros(2), np.zeros(2), 0.0
    for t, a in zip(times, accel):
        rate += dt * (-2 * damping * w * rate - w * w * theta - a / length)
        theta += dt * rate
        if t >= path.duration:
            after = max(after, float(np.linalg.norm(theta)))
    return after


def test_the_lower_into_the_bunk_is_shaped_for_the_loaded_pendulum_and_leaves_less_swing():
    from crane import description as desc
    point = (desc.BUNK.centre[0], desc.BUNK.centre[1], desc.BUNK.bed_height + 0.5)
    swings = {}
    for kind in ("none", Settings().lower_shaper):
        planner = MotionPlanner(Settings(lower_shaper=kind))
        lifted = planner.grasp(planner.home_joints, (4.0, 0.0, 0.15), 0.0)[-1].end
        transfer, lower = planner.unload(lifted, point, 0.0)
        assert lower.phase == "lower" and isinstance(lower.path, ShapedPath) == (kind != "none")
        assert np.allclose(planner.centre(lower.path.end), point, atol=1e-3)
        swings[kind] = tip_residual_swing(planner, lower.path)
    assert swings["none"] > math.radians(0.5)       # the plain lower leaves the load swinging
    assert swings[Settings().lower_shaper] < 0.2 * swings["none"], {k: math.degrees(v) for k, v in swings.items()}
