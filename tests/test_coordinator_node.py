"""The coordinator's step object (services/coordinator/node.py): autostart on liveliness, retry
when a service comes back, operator commands, and each action as its key's message."""
from __future__ import annotations

import math

import pytest

from runtime import MalformedMessage
from schemas import codec, frames, keys
from services.coordinator.machine import (CycleCommandOut, Event, Inventory, MotionCommand)
from services.coordinator.node import Coordinator, message_of
from services.coordinator.settings import Settings

NEEDED = {"perception", "trajectory", "can_bridge"}


def node(**settings) -> Coordinator:
    return Coordinator(Settings(**settings), Inventory(), first_request_id=100, needed=NEEDED)


def motions(actions) -> list[MotionCommand]:
    return [a for a in actions if isinstance(a, MotionCommand)]


def test_the_cycle_starts_once_every_needed_service_is_live():
    c = node(autostart=True)
    assert motions(c.tick(0.0)) == [] and c.machine.state == "idle"
    for name in ("perception", "trajectory"):
        assert c.liveliness(name, True, 0.1) == ([], "")
    assert c.tick(0.2) == [] and c.machine.state == "idle"   # can_bridge still missing
    c.liveliness("can_bridge", True, 0.3)
    started = motions(c.tick(0.4))
    assert c.machine.state == "look" and [m.action for m in started] == ["look"]
    assert motions(c.tick(0.5)) == []   # started once


def test_without_autostart_it_waits_for_the_operator():
    c = node(autostart=False)
    for name in NEEDED:
        c.liveliness(name, True, 0.0)
    assert c.tick(0.1) == [] and c.machine.state == "idle"
    assert [m.action for m in motions(c.control("start", 0.2))] == ["look"]
    with pytest.raises(MalformedMessage, match="unknown cycle_control command 'dance'"):
        c.control("dance", 0.3)


def test_a_step_is_retried_at_once_when_its_service_comes_back():
    c = node(autostart=True)
    for name in NEEDED:
        c.liveliness(name, True, 0.0)
    first = motions(c.tick(0.1))
    assert c.machine.state == "look"
    assert c.liveliness("trajectory", False, 0.2) == ([], "lost")
    actions, change = c.liveliness("trajectory", True, 0.3)
    again = motions(actions)
    assert change == "back" and [m.action for m in again] == ["look"]
    assert again[0].request_id != first[0].request_id   # a new request for the same step
    assert c.liveliness("grasp", True, 0.4) == ([], "")  # a first appearance is no comeback


def test_each_action_goes_out_as_its_keys_message():
    key, event = message_of(Event(3, "verify", "unload", "transition", "2 log(s) held", 1), 12.5)
    assert key == "cycle_events" and (event.cycle, event.to_state, event.reason) == (3, "unload", "2 log(s) held")
    assert codec.seconds(event.header.stamp) == pytest.approx(12.5)
    key, request = message_of(MotionCommand(7, "unload", point=(0.6, -3.5, 2.1), yaw=math.pi), 1.0)
    assert key == "motion_request" and request.action == "unload" and request.header.frame_id == frames.BASE
    assert (request.grasp.position.x, request.grasp.position.z, request.grasp.yaw) == pytest.approx((0.6, 2.1, math.pi))
    assert math.isnan(request.return_slew)
    key, inventory = message_of(Inventory(cycles=2, logs_loaded=3, cycle_times=[50.0, 60.0]), 2.0)
    assert key == "inventory" and inventory.logs_loaded == 3 and list(inventory.cycle_times) == [50.0, 60.0]
    assert message_of(CycleCommandOut("stop", 4), 3.0)[0] == "cycle_command"
    for key_name, msg in (("cycle_events", event), ("motion_request", request), ("inventory", inventory)):
        assert codec.decode(codec.encode(msg), keys.lookup(key_name).msgtype) is not None   # the key's type
    with pytest.raises(TypeError, match="not a coordinator action"):
        message_of("nonsense", 0.0)


def test_joint_states_give_the_machine_the_slew_the_rotator_and_every_joint():
    c = node()
    names = ["slew", "main_boom", "outer_boom", "telescope", "rotator"]
    state = codec.msgtype("sensor_msgs/msg/JointState")(
        header=codec.header(1.0, frames.BASE), name=names, position=[0.3, 1.0, -0.4, 0.5, 1.2],
        velocity=[0.0] * 5, effort=[])
    assert c.joint_states(state, 1.0) == []
    assert (c.machine.slew, c.machine.rotator) == (0.3, 1.2)
    assert c.machine.joints == dict(zip(names, [0.3, 1.0, -0.4, 0.5, 1.2]))
    partial = codec.msgtype("sensor_msgs/msg/JointState")(
        header=codec.header(2.0, frames.BASE), name=["slew"], position=[0.1], velocity=[0.0], effort=[])
    c.joint_states(partial, 2.0)          # a slew alone: the joints known before stay
    assert c.machine.slew == 0.1 and c.machine.joints["slew"] == 0.3
