"""The simulated PLC's setpoint smoothing (sim/plant/ramp.py)."""
import numpy as np
import pytest

from sim.plant.ramp import SetpointFilter


def test_a_step_is_followed_smoothly_and_reached():
    f = SetpointFilter(tau_s=0.03)
    f.update({"slew": 0.0}, 0.0)
    f.update({"slew": 1.0}, 0.0)
    times = np.arange(0.0, 0.4, 1 / 240)
    samples = [f.sample(t) for t in times]
    pos = np.array([p["slew"] for p, _ in samples])
    vel = np.array([v["slew"] for _, v in samples])
    assert np.all(np.diff(pos) >= 0) and pos[0] == pytest.approx(0.0) and pos[-1] == pytest.approx(1.0, abs=1e-3)
    assert vel[0] == pytest.approx(0.0, abs=1e-9)          # no velocity jump at the step
    np.testing.assert_allclose(vel[1:-1], np.gradient(pos, times)[1:-1], atol=0.3)


def test_uneven_setpoints_along_a_ramp_give_an_even_speed():
    f = SetpointFilter(tau_s=0.03)
    rng = np.random.default_rng(0)
    t, arrivals = 0.0, []
    while t < 2.0:
        arrivals.append(t)
        t += rng.uniform(0.01, 0.03)     # 10-30 ms apart, as the bridge forwards them
    speeds = []
    for a, b in zip(arrivals, arrivals[1:]):
        f.update({"slew": 0.5 * a}, a)  # the trajectory moves at 0.5 rad/s
        for s in np.arange(a, b, 1 / 240):
            speeds.append(f.sample(s)[1]["slew"])
    steady = np.array(speeds[len(speeds) // 2:])
    assert np.all(np.abs(steady - 0.5) < 0.2)


def test_the_first_setpoint_after_a_reset_is_applied_as_it_is():
    f = SetpointFilter()
    f.update({"slew": 0.3}, 5.0)
    f.reset()
    assert f.sample(0.0) == ({}, {})
    f.update({"slew": -0.4}, 0.0)
    assert f.sample(0.0)[0] == {"slew": -0.4}
