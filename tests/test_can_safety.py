"""The CAN bridge's safety layer as pure functions: watchdog, clamp, heartbeat loss, e-stop."""
import math

import pytest

from crane.description import ACTUATED_JOINTS, ALL_JOINTS, JOINT_LIMITS
from schemas import codec
from services.can_bridge import safety
from services.can_bridge.messages import setpoint_positions

SETTINGS = safety.SafetySettings(joints=ACTUATED_JOINTS, limits=JOINT_LIMITS, setpoint_timeout_s=0.2, max_jump=0.3)
HOME = {"slew": 0.0, "main_boom": 0.2, "outer_boom": -1.0, "telescope": 0.5, "rotator": 0.0}


def sp(t, **changes):
    return safety.Setpoint({**HOME, **changes}, t)


def run(state, now, measured=HOME, **kw):
    return safety.step(state, safety.CycleInputs(now=now, measured=measured, **kw), SETTINGS)


def codes(events):
    return [(e.code, e.active) for e in events]


def following(t=1.0, **changes):
    state, cmd, _ = run(safety.SafetyState(), t - 0.05)          # hold at measured (no setpoint yet)
    state, cmd, _ = run(state, t, setpoint=sp(t - 0.001, **changes))
    assert cmd.mode == "follow"
    return state


def test_waits_for_every_encoder_before_commanding():
    state, cmd, events = run(safety.SafetyState(), 0.0, measured={"slew": 0.0})
    assert cmd.positions is None and not cmd.valves_enabled and cmd.mode == "waiting"
    state, cmd, _ = run(state, 0.01)
    assert cmd.mode == "hold" and cmd.positions == HOME and cmd.valves_enabled


def test_follows_a_fresh_setpoint():
    state = following(slew=0.1)
    state, cmd, events = run(state, 1.05, setpoint=sp(1.04, slew=0.12), grapple=1)
    assert cmd.mode == "follow" and cmd.positions["slew"] == 0.12 and cmd.grapple == 1 and cmd.valves_enabled
    assert events == []


def test_watchdog_holds_measured_positions_when_setpoints_go_stale():
    state = following(slew=0.1)
    moved = {**HOME, "slew": 0.07}
    state, cmd, events = run(state, 1.0 + 0.21, measured=moved, setpoint=sp(0.999, slew=0.1), grapple=1)
    assert cmd.mode == "hold" and cmd.positions == moved and cmd.valves_enabled
    assert cmd.grapple == 1  # a held log stays held
    assert codes(events) == [("stale_setpoint", True)]
    # the hold is latched: a joint that sags is pulled back, not followed
    state, cmd, events = run(state, 1.3, measured={**moved, "main_boom": 0.15}, setpoint=sp(0.999, slew=0.1))
    assert cmd.positions == moved and events == []
    # a new setpoint resumes following and clears the fault
    state, cmd, events = run(state, 1.4, measured=moved, setpoint=sp(1.395, slew=0.08))
    assert cmd.mode == "follow" and cmd.positions["slew"] == 0.08
    assert codes(events) == [("stale_setpoint", False)]


def test_setpoint_exactly_at_the_timeout_is_still_fresh():
    assert not safety.setpoint_is_stale(sp(1.0), 1.2, 0.2, -math.inf)
    assert safety.setpoint_is_stale(sp(1.0), 1.2001, 0.2, -math.inf)
    assert safety.setpoint_is_stale(None, 1.0, 0.2, -math.inf)
    assert safety.setpoint_is_stale(sp(1.0), 1.01, 0.2, not_before=1.0)
    assert not safety.setpoint_is_stale(sp(1.0), 0.99, 0.2, -math.inf)  # clock read a tick earlier


def test_setpoint_from_before_a_sim_clock_reset_is_stale():
    state = following(t=100.0, slew=0.1)
    state, cmd, events = run(state, 0.5, setpoint=sp(99.999, slew=0.1))  # the plant reset to t = 0.5
    assert cmd.mode == "hold" and codes(events) == [("stale_setpoint", True)]


def test_clamp_to_table_4_2():
    clamped, changed = safety.clamp_setpoint({**HOME, "main_boom": 1.5, "telescope": 0.0}, JOINT_LIMITS)
    assert clamped["main_boom"] == 1.309 and clamped["telescope"] == 0.13
    assert sorted(j for j, _, _ in changed) == ["main_boom", "telescope"]
    assert safety.clamp_setpoint(HOME, JOINT_LIMITS) == (HOME, [])


def test_out_of_range_setpoint_is_clamped_and_reported_once_per_change():
    start = {**HOME, "outer_boom": 0.0}
    state, _, _ = run(safety.SafetyState(), 0.9, measured=start)
    state, cmd, events = run(state, 1.0, measured=start, setpoint=sp(0.99, outer_boom=0.1))
    assert cmd.mode == "follow" and cmd.positions["outer_boom"] == 0.035
    assert codes(events) == [("setpoint_clamped", True)] and "outer_boom" in events[0].detail
    state, cmd, events = run(state, 1.01, measured=start, setpoint=sp(1.0, outer_boom=0.12))
    assert events == []  # same joint still clamped: no repeat
    state, cmd, events = run(state, 1.02, measured=start, setpoint=sp(1.01, outer_boom=0.01))
    assert cmd.positions["outer_boom"] == 0.01 and codes(events) == [("setpoint_clamped", False)]


def test_a_setpoint_far_from_the_commanded_position_is_refused():
    state = following(slew=0.1)
    state, cmd, events = run(state, 1.01, setpoint=sp(1.005, slew=0.9))
    assert cmd.mode == "hold" and cmd.positions["slew"] == 0.0  # measured, not 0.9
    assert codes(events) == [("setpoint_jump", True)]


def test_lost_heartbeat_is_a_fault_that_locks_the_valves():
    state = following(slew=0.1)
    without = {j: v for j, v in HOME.items() if j != "main_boom"}
    state, cmd, events = run(state, 1.01, measured=without, lost=frozenset({"main_boom"}),
                             setpoint=sp(1.005, slew=0.1), grapple=1)
    assert cmd.mode == "fault" and not cmd.valves_enabled and cmd.grapple == safety.GRAPPLE_HOLD
    assert cmd.positions["main_boom"] == HOME["main_boom"]  # its last command, not a guess
    assert codes(events) == [("heartbeat_lost", True)] and "main_boom" in events[0].detail
    assert events[0].subject == "main_boom"   # typed: nobody parses the detail for the node
    # back: held until a setpoint that came after the recovery
    state, cmd, events = run(state, 1.5, setpoint=sp(1.005, slew=0.1))
    assert cmd.mode == "hold" and set(codes(events)) == {("heartbeat_lost", False), ("stale_setpoint", True)}
    assert {(e.code, e.subject) for e in events} == {("heartbeat_lost", "main_boom"), ("stale_setpoint", "")}
    state, cmd, events = run(state, 1.52, setpoint=sp(1.51, slew=0.05))
    assert cmd.mode == "follow"


def test_lost_nodes_by_heartbeat_age_never_seen_and_feedback_age():
    hb = {"slew": 10.0, "plc": 9.8, "rotator": None}
    fb = {"slew": 10.0, "rotator": None}
    assert safety.lost_nodes(hb, fb, 10.1, 9.9, 0.35, 0.1) == frozenset()
    assert safety.lost_nodes(hb, fb, 10.3, 9.9, 0.35, 0.1) == {"slew", "plc", "rotator"}
    assert safety.lost_nodes({"slew": 10.3}, {"slew": 10.0}, 10.3, 0.0, 0.35, 0.1) == {"slew"}


def test_estop_latches_until_reset_and_needs_a_new_setpoint_after_it():
    state = following(slew=0.1)
    moved = {**HOME, "slew": 0.05}
    state, cmd, events = run(state, 1.01, measured=moved, estop=True, setpoint=sp(1.005, slew=0.1), grapple=0)
    assert cmd.mode == "estop" and not cmd.valves_enabled and cmd.grapple == safety.GRAPPLE_HOLD
    assert cmd.positions == moved and codes(events) == [("estop", True)]
    # setpoints keep coming while engaged: ignored
    state, cmd, events = run(state, 1.5, measured=HOME, estop=True, setpoint=sp(1.49, slew=0.1))
    assert cmd.mode == "estop" and cmd.positions == moved and events == []
    # reset: the setpoint from before the reset does not move the crane
    state, cmd, events = run(state, 1.51, measured=moved, estop=False, setpoint=sp(1.49, slew=0.1))
    assert cmd.mode == "hold" and cmd.positions == moved and codes(events) == [("estop", False)]
    state, cmd, events = run(state, 1.52, measured=moved, setpoint=sp(1.515, slew=0.06))
    assert cmd.mode == "follow" and cmd.positions["slew"] == 0.06


def js(names, positions):
    import numpy as np
    return codec.msgtype("sensor_msgs/msg/JointState")(
        header=codec.header(0.0), name=names, position=np.array(positions, dtype=float),
        velocity=np.zeros(0), effort=np.zeros(0))


def test_setpoint_message_parsing_refuses_bad_input_with_the_reason():
    names = list(ACTUATED_JOINTS)
    assert setpoint_positions(js(names + ["tong_left"], [0, 0.1, -1, 0.5, 0, 0.3]), ACTUATED_JOINTS, ALL_JOINTS) == \
        {"slew": 0, "main_boom": 0.1, "outer_boom": -1, "telescope": 0.5, "rotator": 0}
    for msg, reason in [
        (js(names, [0, 0, 0, 0.5]), "names but"),
        (js(names[:4], [0, 0, 0, 0.5]), "no setpoint for rotator"),
        (js(names[:4] + ["boom"], [0] * 5), "unknown joint 'boom'"),
        (js(names, [0, math.nan, 0, 0.5, 0]), "main_boom setpoint is nan"),
        (js(names[:4] + ["slew"], [0] * 5), "repeated"),
    ]:
        with pytest.raises(ValueError, match=reason):
            setpoint_positions(msg, ACTUATED_JOINTS, ALL_JOINTS)
