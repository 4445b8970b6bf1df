"""sim.probe_swing: the ring-down figures from a known damped swing, and refused arguments."""
import math

import numpy as np
import pytest

from sim.probe_swing import main, swing_figures


def test_the_period_and_damping_of_a_ring_down_are_recovered():
    period, damping = 2.4, 0.15
    w = 2 * math.pi / period
    wd = w * math.sqrt(1 - damping ** 2)
    t = np.arange(0.0, 12.0, 0.02)
    after = t >= 2.0
    swing = np.where(after, 0.1 * np.exp(-damping * w * (t - 2.0)) * np.cos(wd * (t - 2.0)), 0.05)
    f = swing_figures(t, np.abs(swing), swing, np.zeros_like(t), ended=2.0)
    assert f["period"] == pytest.approx(period / math.sqrt(1 - damping ** 2), rel=0.03)
    assert f["damping"] == pytest.approx(damping, abs=0.03)
    assert f["peak"] == pytest.approx(math.degrees(0.05)) and f["residual"] == pytest.approx(math.degrees(0.1))


@pytest.mark.parametrize("argv", [["--loads", "0"], ["--hold", "0"], ["--set", "plant.speed=2"]])
def test_bad_arguments_are_refused(argv, capsys):
    with pytest.raises(SystemExit):
        main(argv)
    assert "--" in capsys.readouterr().err
