"""The CAN bridge as a real process: Zenoh setpoints -> CANopen frames over python-can udp_multicast
-> the simulated PLC and encoders (in this test process, with a first-order joint model) ->
JointState on Zenoh. Each test has its own multicast group and port and its own Zenoh namespace.
"""
import random
import threading
import time
import uuid

import canopen
import numpy as np
import pytest

from crane.description import ACTUATED_JOINTS
from schemas import codec
from canbus import GRAPPLE_CLOSE, GRAPPLE_HOLD, CanBusSettings, load_network, open_network
from schemas.canopen import MAP_DIR
from sim.can_devices import SimulatedCraneDevices
from tests import procs

HOME = {"slew": 0.0, "main_boom": 0.2, "outer_boom": -1.0, "telescope": 0.5, "rotator": 0.0}


class JointModel:
    """The plant's stand-in: each joint follows the PLC's target with time constant tau."""

    def __init__(self, devices: SimulatedCraneDevices, initial: dict, tau: float = 0.05, rate: float = 200.0):
        self.devices = devices
        self.positions = dict(initial)
        self._stop = threading.Event()
        self._gain = 1.0 - np.exp(-1.0 / (rate * tau))
        self._dt = 1.0 / rate
        devices.update_positions(self.positions)
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.wait(self._dt):
            targets = self.devices.setpoints()
            if targets:
                for j in self.positions:
                    self.positions[j] += (targets[j] - self.positions[j]) * self._gain
            self.devices.update_positions(self.positions)

    def stop(self):
        self._stop.set()
        self._thread.join()


class Stream:
    """Puts joint_setpoints at 100 Hz like the trajectory service; `target` can change, `stop` ends it."""

    def __init__(self, put, target: dict):
        self.target = dict(target)
        self._put = put
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        JointState = codec.msgtype("sensor_msgs/msg/JointState")
        while not self._stop.wait(0.01):
            names = list(self.target)
            self.last_put = time.time()
            self._put(JointState(header=codec.header(self.last_put), name=names,
                                 position=np.array([self.target[j] for j in names]),
                                 velocity=np.zeros(len(names)), effort=np.zeros(0)))

    def stop(self):
        self._stop.set()
        self._thread.join()


def wait_for(predicate, timeout=3.0, what="condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.01)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


class Inbox:
    def __init__(self, queue):
        self.queue = queue
        self.seen = []

    def drain(self):
        while not self.queue.empty():
            self.seen.append(self.queue.get())
        return self.seen

    def latest(self):
        self.drain()
        return self.seen[-1] if self.seen else None


@pytest.fixture
def can_bus(monkeypatch):
    """A multicast group and port of this test's own, inherited by the bridge process."""
    settings = CanBusSettings(channel=f"239.74.{random.randint(1, 254)}.{random.randint(1, 254)}",
                              port=30000 + uuid.uuid4().int % 30000)
    monkeypatch.setenv("LOADER_CAN_CHANNEL", settings.channel)
    monkeypatch.setenv("LOADER_CAN_PORT", str(settings.port))
    return settings


def _start(request, can_bus, initial):
    devices = SimulatedCraneDevices(can_bus)
    model = JointModel(devices, initial)
    request.addfinalizer(devices.close)
    request.addfinalizer(model.stop)
    return devices, model


@pytest.fixture
def rig(request, zenoh_ns, wall_config, can_bus):
    initial = getattr(request, "param", HOME)
    devices, model = _start(request, can_bus, initial)
    z = procs.session()
    states_sub, states = procs.typed_sub(z, "joint_states")
    faults_sub, faults = procs.typed_sub(z, "crane_faults")
    rig = type("Rig", (), {})()
    rig.devices, rig.model, rig.z, rig.can_bus = devices, model, z, can_bus
    rig.states, rig.faults = Inbox(states), Inbox(faults)
    rig.put_setpoint = procs.typed_pub(z, "joint_setpoints")
    rig.put_estop = procs.typed_pub(z, "estop")
    rig.put_grapple = procs.typed_pub(z, "grapple_command")
    rig.streams = []

    def stream(target):
        s = Stream(rig.put_setpoint, target)
        rig.streams.append(s)
        return s

    def fault(code, active=True):
        return wait_for(lambda: next((f for f in rig.faults.drain() if f.code == code and f.active == active), None),
                        what=f"fault {code} active={active}")

    rig.stream, rig.fault = stream, fault
    try:
        with procs.running("services.can_bridge", zsession=z) as proc:
            rig.proc = proc
            wait_for(lambda: (m := rig.states.latest()) is not None and len(m.name) == 5, 10.0,
                     "joint_states with all five joints")
            yield rig
            for s in rig.streams:
                s.stop()
    finally:
        z.close()


def positions(msg):
    return dict(zip(msg.name, msg.position))


def test_setpoint_on_zenoh_reaches_the_joint_over_canopen_and_returns_as_joint_state(rig):
    assert rig.states.latest().name == list(ACTUATED_JOINTS)
    target = {**HOME, "slew": 0.15, "telescope": 0.62}
    rig.stream(target)
    # the PLC node received the set in RPDO frames (0.1 mrad / 0.1 mm units)
    got = wait_for(lambda: (t := rig.devices.setpoints()) and abs(t["slew"] - 0.15) < 1e-4 and t, what="PLC target")
    assert abs(got["telescope"] - 0.62) < 1e-4 and rig.devices.valves_enabled
    # the joint moved and the encoders' TPDOs came back as JointState
    def arrived():
        state = positions(rig.states.latest())
        return abs(state["slew"] - 0.15) < 1e-3 and abs(state["telescope"] - 0.62) < 1e-4 and state
    state = wait_for(arrived, what="slew and telescope feedback")
    assert abs(state["main_boom"] - 0.2) < 1e-3 and abs(state["outer_boom"] + 1.0) < 1e-3
    # the PLC's diagnostic counters, read by SDO over the bus like a service tool would
    tool = open_network(rig.can_bus)
    try:
        plc = tool.add_node(canopen.RemoteNode(0x20, str(load_network().plc.eds)))
        assert plc.sdo[0x2100].raw > 10 and plc.sdo[0x2101].raw == rig.devices.stats["missed_cycles"]
    finally:
        tool.disconnect()


def test_grapple_command_reaches_the_plc(rig):
    rig.stream(HOME)
    GrappleCommand = codec.msgtype("loader_msgs/msg/GrappleCommand")
    assert rig.devices.grapple_command() == GRAPPLE_HOLD
    rig.put_grapple(GrappleCommand(header=codec.header(time.time()), command=GRAPPLE_CLOSE))
    wait_for(lambda: rig.devices.grapple_command() == GRAPPLE_CLOSE, what="grapple close at the PLC")


def test_stale_setpoints_make_the_bridge_hold_measured_positions_and_report(rig):
    rig.model._gain = 1.0 - np.exp(-1.0 / (200 * 0.5))  # a slow joint: far from its target when the stream stops
    stream = rig.stream({**HOME, "slew": 0.15})
    wait_for(lambda: (t := rig.devices.setpoints()) and abs(t["slew"] - 0.15) < 1e-4, what="following")
    wait_for(lambda: positions(rig.states.latest())["slew"] > 0.01, what="the slew moving")
    stream.stop()
    fault = rig.fault("stale_setpoint")
    assert "holding" in fault.detail
    # the hold comes from the stream's silence (feedback_timeout), not early: the fault's stamp is
    # at least the stale timeout after the last setpoint put
    assert codec.seconds(fault.header.stamp) - stream.last_put >= 0.2 * 0.9
    held = wait_for(lambda: (t := rig.devices.setpoints()) and t["slew"] < 0.14 and t, what="the hold at the PLC")
    assert held["slew"] > 0.01  # where the joint was, not where it was going
    # an active hold: over the next 20 PLC cycles the bridge keeps sending the same positions,
    # with the valves enabled
    sets = rig.devices.stats["received_sets"]
    wait_for(lambda: rig.devices.stats["received_sets"] >= sets + 20, what="20 more PLC cycles")
    assert rig.devices.valves_enabled
    assert abs(rig.devices.setpoints()["slew"] - held["slew"]) < 1e-3


@pytest.mark.parametrize("rig", [{**HOME, "outer_boom": 0.0}], indirect=True)
def test_out_of_range_setpoint_is_clamped_and_reported(rig):
    rig.stream({**HOME, "outer_boom": 0.1})  # Table 4.2: outer_boom max 0.035
    fault = rig.fault("setpoint_clamped")
    assert "outer_boom" in fault.detail
    wait_for(lambda: (t := rig.devices.setpoints()) and abs(t["outer_boom"] - 0.035) < 1e-4, what="clamped target")


def test_lost_encoder_heartbeat_is_a_fault_not_a_silent_freeze(rig):
    rig.stream(HOME)
    wait_for(lambda: rig.devices.valves_enabled, what="valves enabled")
    rig.devices.power_off("main_boom")
    fault = rig.fault("heartbeat_lost")
    assert "main_boom" in fault.detail
    wait_for(lambda: not rig.devices.valves_enabled, what="valves locked")
    # no frozen value: once a state without main_boom came, the next ten lack it too
    first = len(wait_for(lambda: (seen := rig.states.drain()) and "main_boom" not in seen[-1].name and seen,
                         what="joint_states without main_boom"))
    wait_for(lambda: len(rig.states.drain()) >= first + 10, what="ten more joint_states")
    later = rig.states.seen[first:first + 10]
    assert all("main_boom" not in m.name for m in later)
    rig.devices.power_on("main_boom")  # reboots: the bridge sets it up and starts it again
    rig.fault("heartbeat_lost", active=False)
    wait_for(lambda: "main_boom" in rig.states.latest().name, what="main_boom back")
    wait_for(lambda: rig.devices.valves_enabled, what="valves enabled again")


def test_estop_stops_everything_until_reset(rig):
    EStop = codec.msgtype("loader_msgs/msg/EStop")
    stream = rig.stream({**HOME, "slew": 0.05})
    wait_for(lambda: (t := rig.devices.setpoints()) and abs(t["slew"] - 0.05) < 1e-4, what="following")
    rig.put_estop(EStop(header=codec.header(time.time()), engaged=True, reason="test"))
    rig.fault("estop")
    wait_for(lambda: not rig.devices.valves_enabled, what="valves locked")
    held = rig.devices.setpoints()
    stream.target = {**HOME, "slew": 0.1}  # the stream goes on while engaged: ignored
    sets = rig.devices.stats["received_sets"]
    wait_for(lambda: rig.devices.stats["received_sets"] >= sets + 20, what="20 more PLC cycles")
    assert rig.devices.setpoints() == held and not rig.devices.valves_enabled
    assert rig.devices.grapple_command() == GRAPPLE_HOLD
    rig.put_estop(EStop(header=codec.header(time.time()), engaged=False, reason="test reset"))
    rig.fault("estop", active=False)
    wait_for(lambda: (t := rig.devices.setpoints()) and abs(t["slew"] - 0.1) < 1e-4, what="following after reset")


def test_bad_setpoint_is_refused_and_the_bridge_keeps_running(rig):
    JointState = codec.msgtype("sensor_msgs/msg/JointState")
    rig.put_setpoint(JointState(header=codec.header(time.time()), name=["slew"], position=np.array([0.1]),
                                velocity=np.zeros(0), effort=np.zeros(0)))
    fault = rig.fault("bad_setpoint")
    assert "no setpoint for" in fault.detail
    rig.stream({**HOME, "slew": 0.02})
    rig.fault("bad_setpoint", active=False)
    wait_for(lambda: (t := rig.devices.setpoints()) and abs(t["slew"] - 0.02) < 1e-4, what="following")
    health = procs.query_health(rig.z, "can_bridge")
    assert health.malformed >= 1 and health.errors == 0


def test_encoder_whose_scaling_disagrees_with_the_map_is_not_started(request, zenoh_ns, wall_config, can_bus, tmp_path):
    # the bridge's map says the slew encoder has 4096 steps/rev; the device reports 16384 by SDO (6001h)
    for eds in MAP_DIR.glob("*.eds"):
        (tmp_path / eds.name).write_text(eds.read_text())
    rotary = tmp_path / "slew_4096.eds"
    rotary.write_text((MAP_DIR / "eam360b_rotary.eds").read_text().replace(
        "ParameterName=Measuring units per revolution\nObjectType=0x7\nDataType=0x0007\nAccessType=rw\nDefaultValue=16384",
        "ParameterName=Measuring units per revolution\nObjectType=0x7\nDataType=0x0007\nAccessType=rw\nDefaultValue=4096"))
    text = (MAP_DIR / "network.toml").read_text()
    slew = text.index('joint = "slew"')
    text = text[:slew] + text[slew:].replace('eds = "eam360b_rotary.eds"', 'eds = "slew_4096.eds"', 1).replace(
        "steps_per_rev = 16384", "steps_per_rev = 4096", 1)
    (tmp_path / "network.toml").write_text(text)
    wall_config.write_text(wall_config.read_text().replace(
        "[can_bridge]\n", f'[can_bridge]\nnetwork_map = "{tmp_path / "network.toml"}"\n'))
    devices, _ = _start(request, can_bus, HOME)
    z = procs.session()
    _, faults = procs.typed_sub(z, "crane_faults")
    _, states = procs.typed_sub(z, "joint_states")
    try:
        with procs.running("services.can_bridge", zsession=z):
            inbox = Inbox(faults)
            mismatch = wait_for(lambda: next((f for f in inbox.drain() if f.code == "config_mismatch"), None),
                                5.0, "config_mismatch fault")
            assert "6001h is 16384" in mismatch.detail
            time.sleep(0.5)
            assert all("slew" not in m.name for m in Inbox(states).drain())  # never started, never reported
            assert devices.setpoints() is None  # the bridge commands nothing without every encoder
            # positive control: a joint_states put in the same window does reach the inbox
            procs.typed_pub(z, "joint_states")(codec.msgtype("sensor_msgs/msg/JointState")(
                header=codec.header(0.0), name=["control"], position=np.zeros(1), velocity=np.zeros(0),
                effort=np.zeros(0)))
            seen = wait_for(lambda: next((m for m in Inbox(states).drain() if "control" in m.name), None),
                            5.0, "the control joint_states")
            assert list(seen.name) == ["control"]
    finally:
        z.close()
