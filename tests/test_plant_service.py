"""The plant as a real process over Zenoh (direct mode: no CAN bus needed)."""
import json
import math
import queue
import time

import numpy as np
import pytest

from schemas import codec
from sim.scenes import scene_to_json, table43_scene
from tests import procs
from tests.procs import running, session, typed_pub, typed_sub


def next_message(inbox, timeout=20.0, where=lambda m: True):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            msg = inbox.get(timeout=max(0.01, deadline - time.monotonic()))
        except queue.Empty:
            break
        if where(msg):
            return msg
    raise AssertionError("no matching message in time")


def sim_command(command, scene="", seed=0):
    return codec.msgtype("loader_msgs/msg/SimCommand")(
        header=codec.header(0.0), command=command, scene=scene, seed=seed)


@pytest.mark.slow
def test_plant_process_publishes_cameras_truth_clock_and_obeys_commands(zenoh_ns, wall_config):
    z = session()
    try:
        subs = {name: typed_sub(z, name) for name in (
            "sim_clock", "crane_camera", "grapple_camera", "sim_truth_logs",
            "sim_truth_segmentation", "sim_truth_grapple", "sim_truth_joints")}
        joint_states = typed_sub(z, "joint_states")
        command = typed_pub(z, "sim_command")
        setpoints = typed_pub(z, "joint_setpoints")
        with running("sim.plant", "--direct", "--speed", "0", "--scene", "parallel_pair",
                     "--seed", "4", service="plant", zsession=z) as proc:
            clock_a = codec.seconds(next_message(subs["sim_clock"][1]).clock)
            frame = next_message(subs["crane_camera"][1])
            rgb, depth = codec.array_from_image(frame.rgb), codec.array_from_image(frame.depth)
            assert rgb.shape == (360, 640, 3) and depth.shape == (360, 640)
            assert frame.info.k[0] == pytest.approx(320 / math.tan(math.radians(55)))
            assert np.isnan(depth).any() and np.nanmin(depth) > 0.3
            seg = codec.array_from_image(next_message(subs["sim_truth_segmentation"][1]))
            assert {0, 1} <= set(np.unique(seg))
            grapple_view = next_message(subs["grapple_camera"][1])
            assert (grapple_view.rgb.width, grapple_view.rgb.height) == (128, 128)
            assert grapple_view.info.roi.width > 0
            truth = next_message(subs["sim_truth_logs"][1])
            expected = table43_scene(2, 0, 4)
            assert sorted(log.id for log in truth.logs) == [0, 1]
            for log in truth.logs:
                spec = expected.log(log.id)
                assert math.hypot(log.pose.position.x - spec.position[0],
                                  log.pose.position.y - spec.position[1]) < 0.05
            assert next_message(subs["sim_truth_grapple"][1]).log_count == 0
            assert codec.seconds(next_message(subs["sim_clock"][1]).clock) > clock_a

            # Direct mode follows setpoints: slew moves.
            move = codec.msgtype("sensor_msgs/msg/JointState")(
                header=codec.header(0.0), name=["slew"], position=np.array([0.3]),
                velocity=np.zeros(0), effort=np.zeros(0))
            for _ in range(3):
                setpoints(move)
                time.sleep(0.05)
            joints = next_message(subs["sim_truth_joints"][1], where=lambda m: abs(
                m.position[list(m.name).index("slew")] - 0.3) < 0.02)
            assert "grapple_pitch" in joints.name

            # Reset to a scene sent as JSON; then a bad command is refused, the plant lives on.
            command(sim_command("reset", scene_to_json(table43_scene(7, 1, 2)), 2))
            next_message(subs["sim_truth_logs"][1], where=lambda m: len(m.logs) == 3)
            command(sim_command("reset", json.dumps({"name": "bad", "logs": [{"id": 0}]})))
            command(sim_command("explode"))
            health = procs.health_when(z, "plant", lambda h: h.malformed >= 2)
            assert health.malformed == 2 and proc.poll() is None     # the two bad commands, no more
            next_message(subs["sim_truth_logs"][1], where=lambda m: len(m.logs) == 3)
        assert joint_states[1].empty(), "the plant must never publish joint_states"
        assert "logs[0].diameter: missing" in proc.output    # the refused field is named
    finally:
        z.close()
