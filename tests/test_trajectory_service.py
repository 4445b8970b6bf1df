"""The trajectory service as a real process: refusals, phases, setpoint stream, grapple commands.

The test stands in for the crane side only: it answers setpoints with joint_states as a perfectly
following crane would (the CAN bridge and plant have their own tests).
"""
from __future__ import annotations

import contextlib
import queue
import threading
import time
import tomllib

import numpy as np
import pytest

from crane import description as desc
from schemas import codec
from sim.deployment import dump_toml
from tests import procs

T = codec.msgtype
JOINTS = desc.ACTUATED_JOINTS
FAST = {   # quick motions so the test takes seconds
    "control_rate_hz": 50.0, "settle_s": 0.0, "close_time_s": 0.2, "open_time_s": 0.2,
    "max_velocity": {"slew": 2.0, "main_boom": 2.0, "outer_boom": 2.0, "telescope": 2.0, "rotator": 4.0},
    "max_acceleration": {"slew": 4.0, "main_boom": 4.0, "outer_boom": 4.0, "telescope": 4.0, "rotator": 8.0},
    "max_jerk": {"slew": 30.0, "main_boom": 30.0, "outer_boom": 30.0, "telescope": 30.0, "rotator": 60.0},
}


@pytest.fixture
def fast_config(wall_config):
    doc = tomllib.loads(wall_config.read_text())
    doc.setdefault("trajectory", {}).update(FAST)
    wall_config.write_text(dump_toml(doc))
    return wall_config


def request(rid, action, x=0.0, y=0.0, z=0.0, yaw=0.0):
    grasp = T("loader_msgs/msg/Grasp")(
        header=codec.header(time.time()), position=T("geometry_msgs/msg/Point")(x=x, y=y, z=z),
        yaw=yaw, quality=1.0, image_x=0.0, image_y=0.0, image_angle=0.0, image_length=0.0,
        cluster_id=0, request_id=rid)
    return T("loader_msgs/msg/MotionRequest")(header=codec.header(time.time()), request_id=rid,
                                              action=action, grasp=grasp, return_slew=float("nan"))


def follow(zs, stop: threading.Event, start):
    """A crane that goes exactly where the setpoints say, reporting joint_states at 50 Hz."""
    publish = procs.typed_pub(zs, "joint_states")
    current = {"q": np.array(start, float)}
    sub, setpoints = procs.typed_sub(zs, "joint_setpoints")
    while not stop.is_set():
        try:
            while True:
                sp = setpoints.get_nowait()
                current["q"] = np.array([sp.position[list(sp.name).index(j)] for j in JOINTS])
        except queue.Empty:
            pass
        # as the CAN bridge may, in two messages of some joints each (merged by name)
        for part in (slice(0, 2), slice(2, 5)):
            publish(T("sensor_msgs/msg/JointState")(
                header=codec.header(time.time()), name=list(JOINTS[part]), position=current["q"][part],
                velocity=np.zeros(len(JOINTS[part])), effort=np.zeros(0)))
        time.sleep(0.02)
    sub.undeclare()


def wait_for(inbox, pred, timeout):
    deadline = time.monotonic() + timeout
    seen = []
    while time.monotonic() < deadline:
        try:
            msg = inbox.get(timeout=0.2)
        except queue.Empty:
            continue
        seen.append(msg)
        if pred(msg):
            return msg, seen
    raise AssertionError(f"timed out; saw {[(m.phase, m.state, m.reason) for m in seen]}")


def test_grasp_phases_setpoints_and_refusal(zenoh_ns, fast_config):
    home = [0.0, 1.2, -0.6, 0.13, 0.0]
    zs = procs.session()
    stop = threading.Event()
    crane = threading.Thread(target=follow, args=(zs, stop, home), daemon=True)
    try:
        _, statuses = procs.typed_sub(zs, "motion_status")
        _, setpoints = procs.typed_sub(zs, "joint_setpoints")
        _, grapple = procs.typed_sub(zs, "grapple_command")
        _, plans = procs.typed_sub(zs, "planned_trajectory")
        crane.start()
        with procs.running("services.trajectory", zsession=zs):
            send = procs.typed_pub(zs, "motion_request").wait_matched()
            send(request(7, "grasp", 9.5, 0.0, 0.2))
            refused, _ = wait_for(statuses, lambda m: m.request_id == 7, 10)
            assert refused.state == "refused" and "beyond" in refused.reason
            send(request(8, "dance"))
            odd, _ = wait_for(statuses, lambda m: m.request_id == 8, 10)
            assert odd.state == "refused" and "unknown action" in odd.reason

            send(request(9, "grasp", 4.0, 0.5, 0.15, 0.3))
            done, seen = wait_for(statuses, lambda m: m.request_id == 9 and m.state != "running", 40)
            assert done.state == "done", done.reason
            assert [m.phase for m in seen if m.request_id == 9 and m.state == "running"] == \
                ["above_target", "descend", "close", "press", "creep", "lift"]
            plan = plans.get(timeout=5)
            assert list(plan.joint_names) == list(JOINTS) and len(plan.points) > 10
            commands = [grapple.get(timeout=2).command for _ in range(4)]
            assert commands == [1, 0, 2, 1]   # on the way: close, open to the grasp opening, hold; close at the target

            # the stream keeps going while idle, at the control rate (50 Hz): judged by the
            # setpoints' own stamps, not by how many arrive in a second of a loaded host's time
            while not setpoints.empty():
                setpoints.get_nowait()
            idle = [setpoints.get(timeout=5) for _ in range(30)]
            gaps = np.diff([codec.seconds(m.header.stamp) for m in idle])
            assert np.median(gaps) == pytest.approx(1 / 50.0, rel=0.2), gaps
            np.testing.assert_allclose(idle[-1].velocity, 0.0)
    finally:
        stop.set()
        crane.join(timeout=2)
        zs.close()


def test_a_service_started_mid_run_times_its_joint_states_wait_from_the_first_clock_message(
        zenoh_ns, tmp_path, monkeypatch):
    # A restarted trajectory service reads 0 on the sim clock until the plant's next message; a
    # request that came before it must not count the whole run (t = 500 s) as waited for joint_states
    # (the loading-restart test's cycle was refused at once, "no fresh joint_states within 80 s").
    doc = tomllib.loads((procs.ROOT / "config" / "sim.toml").read_text())
    doc.setdefault("trajectory", {}).update(FAST, joint_states_wait_s=30.0)
    config = tmp_path / "sim-clock.toml"
    config.write_text(dump_toml(doc))
    monkeypatch.setenv("LOADER_CONFIG", str(config))
    home = [0.0, 1.2, -0.6, 0.13, 0.0]
    zs = procs.session()
    try:
        _, statuses = procs.typed_sub(zs, "motion_status")
        with procs.running("services.trajectory", zsession=zs):
            procs.typed_pub(zs, "motion_request").wait_matched()(request(11, "home"))
            time.sleep(0.5)   # the request waits in the service, on a clock that has not started
            clock, states = procs.typed_pub(zs, "sim_clock"), procs.typed_pub(zs, "joint_states")
            t = 500.0
            deadline = time.monotonic() + 20.0
            status = None
            while status is None and time.monotonic() < deadline:
                clock(T("rosgraph_msgs/msg/Clock")(clock=codec.stamp(t)))
                states(T("sensor_msgs/msg/JointState")(
                    header=codec.header(t), name=list(JOINTS), position=np.array(home),
                    velocity=np.zeros(len(JOINTS)), effort=np.zeros(0)))
                t += 0.02
                time.sleep(0.02)
                with contextlib.suppress(queue.Empty):
                    status = statuses.get_nowait()
            assert status is not None, "no motion_status for the request within 20 s"
            assert status.request_id == 11 and status.state != "refused", status.reason
    finally:
        zs.close()
