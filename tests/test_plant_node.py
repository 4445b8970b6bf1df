"""The plant service's step object (sim/plant/node.py) on a real Plant without Zenoh: direct
setpoints and grapple commands, sim_command resets, pause, and what it publishes and renders."""
from __future__ import annotations

import logging

import numpy as np
import pytest

from runtime import MalformedMessage
from schemas import codec
from schemas.grapple import CLOSE
from sim.plant.node import PlantLoop
from sim.plant.plant import Plant
from sim.plant.settings import CameraSettings, PlantSettings
from sim.scenes import load_scene

T = codec.msgtype


@pytest.fixture
def loop():
    settings = PlantSettings(speed=0.0, direct=True, scene="single_log")
    cameras = CameraSettings(crane_rate_hz=5.0, grapple_rate_hz=0.0)
    plant = Plant(settings, cameras, load_scene(settings.scene, 0))
    out, snapshots = [], []

    def submit(snapshot, wait):
        snapshots.append(snapshot)
        return True

    node = PlantLoop(plant, settings, cameras, None, lambda key, msg: out.append((key, msg)), submit,
                     logging.getLogger("test_plant_node"))
    node.out, node.snapshots = out, snapshots
    yield node
    plant.close()


def run_for(node: PlantLoop, seconds: float) -> None:
    for _ in range(int(round(seconds / node.plant.dt))):
        node.step()


def command(name, scene="", seed=0):
    return T("loader_msgs/msg/SimCommand")(header=codec.header(0.0), command=name, scene=scene, seed=seed)


def test_direct_setpoints_move_the_crane_and_the_clock_truth_and_camera_follow(loop):
    start, t0 = loop.plant.joint_positions()["slew"], loop.plant.time
    loop.on_setpoints(T("sensor_msgs/msg/JointState")(header=codec.header(0.0), name=["slew"],
                                                      position=np.array([start + 0.2]), velocity=np.zeros(0),
                                                      effort=np.zeros(0)))
    loop.on_grapple(T("loader_msgs/msg/GrappleCommand")(header=codec.header(0.0), command=CLOSE))
    run_for(loop, 3.0)
    assert abs(loop.plant.joint_positions()["slew"] - (start + 0.2)) < 0.02
    keys = [k for k, _ in loop.out]
    clocks = [codec.seconds(m.clock) for k, m in loop.out if k == "sim_clock"]
    assert clocks == sorted(clocks) and clocks[-1] - t0 == pytest.approx(3.0, abs=0.05)
    assert len(clocks) >= 3.0 * loop.settings.clock_hz * 0.9
    assert {"sim_truth_logs", "sim_truth_grapple", "sim_truth_joints"} <= set(keys)
    # crane frames at 5 Hz of sim time, no grapple frames at 0 Hz
    assert 14 <= sum(s.crane for s in loop.snapshots) <= 17 and not any(s.grapple for s in loop.snapshots)


def test_bad_commands_are_refused_and_a_reset_and_pause_are_applied(loop):
    with pytest.raises(MalformedMessage, match="unknown command 'explode'"):
        loop.on_command(command("explode"))
    with pytest.raises(MalformedMessage, match="not valid JSON"):
        loop.on_command(command("reset", scene="{broken"))
    with pytest.raises(MalformedMessage, match="grapple_command"):
        loop.on_grapple(T("loader_msgs/msg/GrappleCommand")(header=codec.header(0.0), command=9))
    with pytest.raises(MalformedMessage, match="joint_setpoints"):
        loop.on_setpoints(T("sensor_msgs/msg/JointState")(header=codec.header(0.0), name=["wheel"],
                                                          position=np.array([0.0]), velocity=np.zeros(0),
                                                          effort=np.zeros(0)))
    run_for(loop, 0.5)
    loop.on_command(command("reset", scene="crossed_pair"))
    loop.on_command(command("pause"))
    assert loop.step() == pytest.approx(0.02)   # paused: waits, the physics does not step
    assert loop.plant.scene.name != "single_log"
    t = loop.plant.time
    loop.step()
    assert loop.plant.time == t
    loop.on_command(command("resume"))
    loop.step()
    assert loop.plant.time > t
    # the render worker is handed the new scene with the first snapshot after the reset
    assert [s.scene.name for s in loop.snapshots if s.scene is not None] == ["table43_03_crossed_pair"]
