"""The CAN bridge's step object (services/can_bridge/bridge.py) in this process, without Zenoh: its
handlers, control loop and node supervisor drive the real CraneMaster over python-can
udp_multicast to the simulated PLC and encoders (sim/can_devices.py)."""
from __future__ import annotations

import logging
import threading
import time

import numpy as np
import pytest

from canbus import GRAPPLE_CLOSE, load_network, open_network
from runtime import MalformedMessage
from schemas import codec
from services.can_bridge.bridge import Bridge
from services.can_bridge.master import CraneMaster
from services.can_bridge.settings import Settings
from tests.test_can_bridge import HOME, _start, can_bus, wait_for  # noqa: F401 (fixture)

T = codec.msgtype


def setpoint(positions: dict, t: float):
    return T("sensor_msgs/msg/JointState")(header=codec.header(t), name=list(positions),
                                           position=np.array(list(positions.values()), float),
                                           velocity=np.zeros(len(positions)), effort=np.zeros(0))


@pytest.fixture
def bridge(request, can_bus):
    devices, _model = _start(request, can_bus, HOME)
    settings = Settings(bus=can_bus)
    crane = load_network()
    network = open_network(can_bus)
    master = CraneMaster(network, crane, settings.encoder_cycle_ms, settings.heartbeat_ms)
    out: list[tuple[str, object]] = []
    errors = []
    stopping = threading.Event()
    b = Bridge(settings, crane, master, time.time, lambda key, msg: out.append((key, msg)),
               logging.getLogger("test_can_bridge_node"), stopping, lambda: errors.append(1))
    threads = [threading.Thread(target=b.control_loop, daemon=True), threading.Thread(target=b.supervise, daemon=True)]
    for t in threads:
        t.start()
    b.out, b.devices, b.errors = out, devices, errors
    yield b
    stopping.set()
    for t in threads:
        t.join(timeout=5)
    network.disconnect()


def latest(b: Bridge, key: str):
    return next((m for k, m in reversed(list(b.out)) if k == key), None)


def test_a_setpoint_moves_the_joint_and_comes_back_as_joint_states(bridge):
    wait_for(lambda: (m := latest(bridge, "joint_states")) is not None and len(m.name) == 5, 10.0,
             "joint_states of all five joints")
    target = {**HOME, "slew": 0.2}
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:   # a stream, as the trajectory service sends
        bridge.on_setpoint(setpoint(target, time.time()))
        m = latest(bridge, "joint_states")
        if abs(dict(zip(m.name, m.position))["slew"] - 0.2) < 0.01:
            break
        time.sleep(0.01)
    assert abs(dict(zip(m.name, m.position))["slew"] - 0.2) < 0.01
    assert bridge.stats.cycles > 10 and not bridge.errors


def test_grapple_commands_reach_the_plc_and_bad_ones_are_refused(bridge):
    with pytest.raises(MalformedMessage, match="not OPEN"):
        bridge.on_grapple(T("loader_msgs/msg/GrappleCommand")(header=codec.header(0.0), command=7))
    bridge.on_grapple(T("loader_msgs/msg/GrappleCommand")(header=codec.header(0.0), command=GRAPPLE_CLOSE))
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and bridge.devices.grapple_command() != GRAPPLE_CLOSE:
        bridge.on_setpoint(setpoint(HOME, time.time()))   # the PLC follows only while setpoints flow
        time.sleep(0.01)
    assert bridge.devices.grapple_command() == GRAPPLE_CLOSE
    with pytest.raises(MalformedMessage, match="setpoint refused"):
        bridge.on_setpoint(setpoint({"slew": float("nan")}, time.time()))


def test_setpoints_that_stop_make_a_stale_setpoint_fault(bridge):
    wait_for(lambda: latest(bridge, "joint_states") is not None, 10.0, "joint_states")
    bridge.on_setpoint(setpoint(HOME, time.time()))
    fault = wait_for(lambda: next((m for k, m in list(bridge.out) if k == "crane_faults"
                                   and m.code == "stale_setpoint" and m.active), None), 5.0, "a stale_setpoint fault")
    assert "holding" in fault.detail and fault.subject == ""
