"""The real path: Zenoh setpoints -> CAN bridge -> CANopen frames -> the plant's simulated PLC ->
pybullet joints -> encoder TPDOs -> the bridge's joint_states, all in separate processes."""
import random
import threading
import time
import uuid

import numpy as np
import pytest

from schemas import codec
from sim.plant.plant import HOME
from tests.procs import running, session, typed_pub, typed_sub


def latest(inbox, timeout=10.0, where=lambda m: True):
    deadline, found = time.monotonic() + timeout, None
    while time.monotonic() < deadline:
        while not inbox.empty():
            msg = inbox.get()
            if where(msg):
                found = msg
        if found is not None:
            return found
        time.sleep(0.02)
    raise AssertionError("no matching message in time")


@pytest.mark.slow
def test_setpoints_move_the_plant_through_canopen(zenoh_ns, wall_config, monkeypatch):
    monkeypatch.setenv("LOADER_CAN_CHANNEL", f"239.75.{random.randint(1, 254)}.{random.randint(1, 254)}")
    monkeypatch.setenv("LOADER_CAN_PORT", str(30000 + uuid.uuid4().int % 30000))
    z = session()
    stop = threading.Event()
    try:
        _, states = typed_sub(z, "joint_states")
        _, truth = typed_sub(z, "sim_truth_joints")
        _, grapple = typed_sub(z, "sim_truth_grapple")
        put_setpoints, put_grapple = typed_pub(z, "joint_setpoints"), typed_pub(z, "grapple_command")
        with running("sim.plant", "--speed", "1", "--scene", "single_log", service="plant",
                     zsession=z), running("services.can_bridge", zsession=z):
            home = latest(states, 15.0, lambda m: len(m.name) == 5)
            measured = dict(zip(home.name, home.position))
            assert measured["main_boom"] == pytest.approx(HOME["main_boom"], abs=0.01)
            target = {**HOME, "slew": 0.15}   # within the bridge's 0.2 rad jump limit
            JointState = codec.msgtype("sensor_msgs/msg/JointState")

            def stream():
                names = list(target)
                while not stop.wait(0.01):
                    put_setpoints(JointState(
                        header=codec.header(time.time()), name=names,
                        position=np.array([target[n] for n in names]),
                        velocity=np.zeros(len(names)), effort=np.zeros(0)))

            threading.Thread(target=stream, daemon=True).start()
            put_grapple(codec.msgtype("loader_msgs/msg/GrappleCommand")(
                header=codec.header(time.time()), command=0))
            moved = latest(states, 15.0, lambda m: abs(dict(zip(m.name, m.position)).get("slew", 9) - 0.15)
                           < 0.01 and len(m.name) == 5)
            assert dict(zip(moved.name, moved.position))["telescope"] == pytest.approx(
                HOME["telescope"], abs=0.01)
            plant_side = latest(truth, 5.0)
            assert dict(zip(plant_side.name, plant_side.position))["slew"] == pytest.approx(
                0.15, abs=0.02)
            assert latest(grapple, 10.0, lambda m: m.opening_cm > 140).opening_cm < 147
            stop.set()
    finally:
        stop.set()
        z.close()
