"""The trajectory service's step object (services/trajectory/node.py) on a simulated clock: joints
merged by name, refusals, a motion planned and streamed to its end, a stop, a hold while idle."""
from __future__ import annotations

import math

import numpy as np
import pytest

from crane import description as desc
from runtime import MalformedMessage
from schemas import codec
from services.trajectory.node import JOINT_STATE_MAX_AGE_S, Trajectory
from services.trajectory.settings import Settings

T = codec.msgtype
JOINTS = desc.ACTUATED_JOINTS
FAST = Settings(settle_s=0.0, close_time_s=0.2, open_time_s=0.2, joint_states_wait_s=1.0,
                max_velocity={"slew": 2.0, "main_boom": 2.0, "outer_boom": 2.0, "telescope": 2.0, "rotator": 4.0},
                max_acceleration={"slew": 4.0, "main_boom": 4.0, "outer_boom": 4.0, "telescope": 4.0, "rotator": 8.0},
                max_jerk={"slew": 30.0, "main_boom": 30.0, "outer_boom": 30.0, "telescope": 30.0, "rotator": 60.0})


def joints(names, values):
    return T("sensor_msgs/msg/JointState")(header=codec.header(0.0), name=list(names),
                                           position=np.asarray(values, float), velocity=np.zeros(0),
                                           effort=np.zeros(0))


def request(rid, action, x=0.0, y=0.0, z=0.0, yaw=0.0):
    grasp = T("loader_msgs/msg/Grasp")(
        header=codec.header(0.0), position=T("geometry_msgs/msg/Point")(x=x, y=y, z=z), yaw=yaw,
        quality=1.0, image_x=0.0, image_y=0.0, image_angle=0.0, image_length=0.0, cluster_id=0, request_id=rid)
    return T("loader_msgs/msg/MotionRequest")(header=codec.header(0.0), request_id=rid, action=action,
                                              grasp=grasp, return_slew=math.nan)


class Clock:
    def __init__(self):
        self.t = 0.0

    def now(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.t += dt


def statuses(messages):
    return [(m.request_id, m.phase, m.state) for k, m in messages if k == "motion_status"]


@pytest.fixture
def node():
    n = Trajectory(FAST)
    home = n.planner.home_joints
    # the CAN bridge may report the joints in parts: merged by name, measured once all are known
    n.on_joint_states(joints(JOINTS[:2], home[:2]), 0.0)
    assert n.start_joints(0.0) is None
    n.on_joint_states(joints(JOINTS[2:], home[2:]), 0.0)
    np.testing.assert_allclose(n.start_joints(0.0), home)
    return n


def test_malformed_joint_states_are_refused(node):
    with pytest.raises(MalformedMessage, match="names"):
        node.on_joint_states(joints(JOINTS, [0.0]), 0.0)
    with pytest.raises(MalformedMessage, match="non-finite"):
        node.on_joint_states(joints(["slew"], [math.nan]), 0.0)


def test_idle_it_holds_the_measured_position_and_follows_a_moved_crane(node):
    out, warning = node.control(0.1)
    (key, setpoint), = out
    assert key == "joint_setpoints" and warning == ""
    np.testing.assert_allclose(setpoint.position, node.planner.home_joints)
    moved = node.planner.home_joints + np.array([0.5, 0, 0, 0, 0])
    node.on_joint_states(joints(JOINTS, moved), 0.2)
    out, warning = node.control(0.3)
    assert "crane moved while idle" in warning
    np.testing.assert_allclose(out[0][1].position, moved)


def test_a_grasp_is_planned_streamed_and_done(node):
    clock = Clock()
    assert node.refusal(request(1, "dance"), 0.0).state == "refused"
    assert node.refusal(request(2, "grasp", 4.0, 0.5, 0.15, 0.3), 0.0) is None
    refused = node.plan(request(3, "grasp", 9.5, 0.0, 0.2), clock.now, clock.sleep, lambda: False)
    assert statuses(refused) == [(3, "", "refused")] and "beyond" in refused[0][1].reason
    planned = node.plan(request(4, "grasp", 4.0, 0.5, 0.15, 0.3), clock.now, clock.sleep, lambda: False)
    assert [k for k, _ in planned] == ["planned_trajectory"] and len(planned[0][1].points) > 10
    seen, grapple = [], []
    while clock.t < 120:
        clock.sleep(0.02)
        out, _ = node.control(clock.t)
        setpoint = out[0][1]
        node.on_joint_states(joints(JOINTS, setpoint.position), clock.t)   # a perfect follower
        seen += statuses(out)
        grapple += [m.command for k, m in out if k == "grapple_command"]
        if seen and seen[-1][2] != "running":
            break
    assert [p for _, p, st in seen if st == "running"] == ["above_target", "descend", "close", "press", "creep", "lift"]
    assert seen[-1] == (4, "done", "done") and grapple[-1] == 1   # the tongs left closing on the log


def test_a_stop_ends_the_running_motion_where_its_setpoint_is(node):
    clock = Clock()
    node.plan(request(5, "grasp", 4.0, 0.5, 0.15, 0.3), clock.now, clock.sleep, lambda: False)
    for _ in range(50):
        clock.sleep(0.02)
        out, _ = node.control(clock.t)
        node.on_joint_states(joints(JOINTS, out[0][1].position), clock.t)
    stopped = node.plan(request(6, "stop"), clock.now, clock.sleep, lambda: False)
    assert statuses(stopped) == [(5, "above_target", "failed"), (6, "done", "done")]
    where = out[0][1].position
    clock.sleep(0.02)
    out, _ = node.control(clock.t)
    assert len(out) == 1 and np.max(np.abs(out[0][1].position - where)) < 0.05


def test_without_fresh_joints_a_request_is_refused_after_the_wait(node):
    clock = Clock()
    clock.t = JOINT_STATE_MAX_AGE_S + 0.5   # the last joint_states are stale now
    refused = node.plan(request(7, "home"), clock.now, clock.sleep, lambda: False)
    assert statuses(refused) == [(7, "", "refused")] and "no fresh joint_states" in refused[0][1].reason
    assert clock.t >= JOINT_STATE_MAX_AGE_S + 0.5 + FAST.joint_states_wait_s
