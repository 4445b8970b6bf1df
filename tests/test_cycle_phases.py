"""Cutting a cycle's simulated time into phases from the coordinator's events and the motion
statuses (sim/cycle_phases.py)."""
from __future__ import annotations

import pytest

from schemas import codec
from sim.cycle_phases import PHASES, cycle_phases, log_volume_m3, phase_statistics

T = codec.msgtype


def event(t, cycle, to_state, from_state="", kind="transition"):
    return T("loader_msgs/msg/CycleEvent")(header=codec.header(t), cycle=cycle, from_state=from_state,
                                           to_state=to_state, kind=kind, reason="", attempt=0)


def status(t, phase, state="running"):
    return T("loader_msgs/msg/MotionStatus")(header=codec.header(t), request_id=1, action="grasp",
                                             phase=phase, state=state, reason="")


def test_a_cycle_is_cut_into_the_operators_phases():
    events = [event(0.0, 0, "look"), event(3.0, 1, "perceive"), event(4.0, 1, "cluster"), event(4.5, 1, "render"),
              event(5.0, 1, "grasp"), event(6.0, 1, "execute"), event(20.0, 1, "verify"), event(24.0, 1, "unload"),
              event(33.0, 1, "release"), event(38.0, 1, "tally"), event(38.1, 2, "look")]
    statuses = [status(6.5, "above_target"), status(10.0, "descend"), status(12.0, "close"), status(14.0, "press"),
                status(15.0, "creep"), status(17.0, "lift"), status(19.9, "done", "done"),
                status(20.5, "face"), status(24.5, "transfer"), status(30.0, "lower"), status(33.5, "open"),
                status(35.0, "return"), status(38.0, "done", "done")]
    (cycle,) = cycle_phases(events, statuses)
    assert cycle["cycle"] == 1
    assert cycle == pytest.approx({"cycle": 1, "perceive": 1.0, "plan": 0.5 + 0.5 + 1.0 + 0.5 + 0.5 + 0.1,
                                   "approach": 3.5, "descend": 2.0, "close": 3.0, "creep": 2.0, "lift": 3.0,
                                   "verify": 0.5 + 3.5, "carry": 5.5 + 3.0, "release": 0.5 + 1.5,
                                   "return": 3.0, "total": 38.1 - 3.0}, abs=1e-6)
    stats = phase_statistics([cycle, {**cycle, "lift": 5.0}])
    assert stats["lift"] == {"mean": 4.0, "median": 4.0} and set(stats) == {*PHASES, "total"}


def test_a_cycle_that_never_grasped_is_left_out_and_no_cycles_give_no_figures():
    events = [event(0.0, 1, "perceive"), event(2.0, 1, "cluster"), event(3.0, 1, "done", kind="done")]
    assert cycle_phases(events, []) == []
    assert phase_statistics([])["total"] == {"mean": None, "median": None}


def test_log_volume():
    assert log_volume_m3(2.5, 0.2) == pytest.approx(3.14159265 * 0.01 * 2.5)


def joints(t, pitch, roll):
    import numpy as np
    return T("sensor_msgs/msg/JointState")(header=codec.header(t), name=["slew", "grapple_pitch", "grapple_roll"],
                                           position=np.array([0.0, pitch, roll]), velocity=np.zeros(3),
                                           effort=np.zeros(0))


def test_swing_is_read_before_the_descent_and_the_opening():
    import math
    from sim.cycle_phases import swing_amplitudes, swing_statistics
    truth = [joints(0.1 * k, 0.05 * math.sin(k), 0.0) for k in range(100)]
    truth += [joints(20.0, 0.03, 0.04)]
    statuses = [status(5.0, "descend"), status(9.0, "descend", "done"), status(20.0, "open")]
    swing = swing_amplitudes(statuses, truth)
    # before 5.0 s: the largest |0.05 sin k| for k in 41..50
    assert swing["approach"] == [pytest.approx(max(abs(0.05 * math.sin(k)) for k in range(41, 51)), abs=1e-4)]
    assert swing["release"] == [pytest.approx(0.05, abs=1e-4)]
    stats = swing_statistics(swing)
    assert stats["release"]["n"] == 1 and stats["release"]["max_deg"] == pytest.approx(2.86, abs=0.01)


def test_the_tilt_is_from_plumb_not_from_the_passive_joints_zero():
    from crane.kinematics import plumb_passive
    from sim.cycle_phases import grapple_tilt
    boom = {"slew": 0.3, "main_boom": 1.2, "outer_boom": -0.6, "telescope": 0.5}
    assert grapple_tilt({**boom, **plumb_passive(boom)}) == pytest.approx(0.0, abs=1e-9)
    assert grapple_tilt({**boom, "grapple_pitch": 0.6 + 0.1, "grapple_roll": 0.0}) == pytest.approx(0.1, abs=1e-9)
    assert grapple_tilt({**boom, "grapple_pitch": 0.6, "grapple_roll": -0.2}) == pytest.approx(0.2, abs=1e-9)


def grapple(t, count):
    import numpy as np
    return T("loader_msgs/msg/GrappleState")(header=codec.header(t), opening_cm=-70.0, opening_confidence=1.0,
                                             log_count=count, count_confidence=1.0,
                                             count_probabilities=np.zeros(0))


def test_a_load_lost_with_the_tongs_shut_is_found_with_its_phase_and_swing():
    from sim.cycle_phases import load_losses
    statuses = [status(0.2, "close"), status(1.0, "lift"), status(5.0, "transfer"), status(9.0, "open"),
                status(12.0, "return")]
    # a pile log rolls off as the tongs close (0.6 s): no loss
    counts = [(0.4, 1), (0.6, 0), (2.0, 2), (6.0, 2), (6.2, 1), (9.5, 0), (12.5, 0)]
    truth = [joints(5.5, 0.2, 0.0), joints(6.1, 0.1, 0.0)]
    losses = load_losses(statuses, [grapple(t, c) for t, c in counts], truth)
    # one log out in the transfer; the opening lets go of the rest, which is no loss
    assert losses == [{"t": 6.2, "action": "grasp", "phase": "transfer", "held_before": 2, "held_after": 1,
                       "swing_deg": pytest.approx(11.5, abs=0.05)}]
