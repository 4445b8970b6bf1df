"""The trajectory service's failure paths against the real plant and the real CAN bridge.

One rig for the module: the pybullet plant (cameras off), the CAN bridge talking CANopen to the
plant's simulated PLC and encoders, and the trajectory service, each a process of its own, on a
Zenoh namespace and a CAN multicast group of their own. Each test starts from wherever the crane
is (its motions stay clear of the bunk); the last one stops the bridge.
"""
from __future__ import annotations

import contextlib
import math
import queue
import random
import time
import uuid

import numpy as np
import pytest

from crane import description as desc
from schemas import codec, keys
from sim.deployment import run_config
from sim.plant.plant import HOME
from tests import procs

T = codec.msgtype
JOINTS = desc.ACTUATED_JOINTS
SLEW = JOINTS.index("slew")
TRACKING_TIMEOUT_S = 2.0   # a motion stalled (by a hold) this long fails: the e-stop test waits for it

pytestmark = pytest.mark.slow


class Inbox:
    """A subscriber's messages with the test-side time each arrived."""

    def __init__(self, zs, name: str):
        self.key = keys.lookup(name)
        self._queue: queue.Queue = queue.Queue()
        self.seen: list[tuple[float, object]] = []
        self._sub = zs.declare_subscriber(self.key.expr, self._on_sample)

    def _on_sample(self, sample) -> None:
        try:   # the tests put malformed joint_states themselves
            self._queue.put((time.monotonic(), codec.decode(sample.payload.to_bytes(), self.key.msgtype)))
        except codec.DecodeError:
            pass

    def drain(self) -> list[tuple[float, object]]:
        while True:
            try:
                self.seen.append(self._queue.get_nowait())
            except queue.Empty:
                return self.seen

    def since(self, t: float) -> list:
        return [m for at, m in self.drain() if at >= t]

    def wait(self, pred, timeout: float, what: str, after: float = 0.0):
        """The first message (arrived after `after`) that satisfies pred; fails loudly on timeout."""
        deadline = time.monotonic() + timeout
        while True:
            for at, msg in self.drain():
                if at >= after and pred(msg):
                    return msg
            if time.monotonic() > deadline:
                tail = [m for _, m in self.seen[-8:]]
                raise AssertionError(f"no {what} on {self.key.name} within {timeout} s; last: {tail}")
            time.sleep(0.02)


def slew_of(state) -> float | None:
    """The measured slew of a joint_states message (None if it has none, or is malformed)."""
    names = list(state.name)
    if "slew" not in names or len(state.position) != len(names):
        return None
    value = float(state.position[names.index("slew")])
    return value if math.isfinite(value) else None


def wait_until(pred, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while True:
        value = pred()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.02)


class Rig:
    def __init__(self, zs):
        self.zs = zs
        self.statuses = Inbox(zs, "motion_status")
        self.setpoints = Inbox(zs, "joint_setpoints")
        self.states = Inbox(zs, "joint_states")
        self.faults = Inbox(zs, "crane_faults")
        self.plans = Inbox(zs, "planned_trajectory")
        self._request = procs.typed_pub(zs, "motion_request")
        self.put_estop = procs.typed_pub(zs, "estop")
        self.put_joint_states = procs.typed_pub(zs, "joint_states")
        self._next_id = 100
        self.bridge: contextlib.ExitStack | None = None
        self.trajectory = None

    def request(self, action: str, yaw: float = 0.0) -> int:
        self._next_id += 1
        grasp = T("loader_msgs/msg/Grasp")(
            header=codec.header(time.time()), position=T("geometry_msgs/msg/Point")(x=0.0, y=0.0, z=0.0),
            yaw=yaw, quality=1.0, image_x=0.0, image_y=0.0, image_angle=0.0, image_length=0.0,
            cluster_id=0, request_id=self._next_id)
        self._request(T("loader_msgs/msg/MotionRequest")(
            header=codec.header(time.time()), request_id=self._next_id, action=action, grasp=grasp,
            return_slew=math.nan))
        return self._next_id

    def outcome(self, rid: int, timeout: float):
        """The final motion_status of request rid (done, failed or refused)."""
        return self.statuses.wait(lambda m: m.request_id == rid and m.state != "running", timeout,
                                  f"outcome of request {rid}")

    def slew(self) -> float:
        def latest():
            for _, m in reversed(self.states.drain()):
                s = slew_of(m)
                if s is not None:
                    return (s,)
            return None
        return wait_until(latest, 5.0, "a joint_states with the slew")[0]

    def look(self, slew: float, timeout: float = 25.0) -> None:
        """A look motion that must finish: the crane at `slew`."""
        rid = self.request("look", slew)
        done = self.outcome(rid, timeout)
        assert done.state == "done", (done.state, done.reason)
        assert abs(self.slew() - slew) < 0.06

    def at_rest(self, window: float = 0.4, tolerance: float = 0.004, timeout: float = 6.0) -> float:
        """Wait until the measured slew stays within `tolerance` for `window` s; returns it."""
        deadline = time.monotonic() + timeout
        while True:
            start = time.monotonic()
            time.sleep(window)
            values = [s for m in self.states.since(start) if (s := slew_of(m)) is not None]
            if len(values) >= 5 and max(values) - min(values) < tolerance:
                return values[-1]
            if time.monotonic() > deadline:
                raise AssertionError(f"the crane did not come to rest within {timeout} s: slew {values[:3]}..{values[-3:]}")

    def health(self, service="trajectory"):
        return procs.query_health(self.zs, service)


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    folder = tmp_path_factory.mktemp("trajectory_faults")
    config = run_config(folder / "config.toml", {
        "clock": {"source": "wall"},
        "cameras": {"crane_rate_hz": 0.0, "grapple_rate_hz": 0.0},   # no rendering: nothing here looks
        # the plant's home pose, so that a look turns the slew only
        "trajectory": {"home": dict(HOME), "tracking_timeout_s": TRACKING_TIMEOUT_S, "settle_s": 0.0,
                       "joint_states_wait_s": 5.0},
    })
    with pytest.MonkeyPatch.context() as env, contextlib.ExitStack() as stack:
        env.setenv("LOADER_ZENOH_NAMESPACE", f"test-{uuid.uuid4().hex[:10]}")
        env.setenv("LOADER_CONFIG", str(config))
        env.setenv("LOADER_CAN_CHANNEL", f"239.76.{random.randint(1, 254)}.{random.randint(1, 254)}")
        env.setenv("LOADER_CAN_PORT", str(30000 + uuid.uuid4().int % 30000))
        zs = procs.session()
        stack.callback(zs.close)
        r = Rig(zs)
        stack.enter_context(procs.running("sim.plant", "--scene", "single_log", service="plant", zsession=zs))
        r.bridge = stack.enter_context(contextlib.ExitStack())
        r.bridge.enter_context(procs.running("services.can_bridge", zsession=zs))
        r.trajectory = stack.enter_context(procs.running("services.trajectory", zsession=zs))
        r.states.wait(lambda m: len(m.name) == 5, 20.0, "joint_states of all five joints")
        r.setpoints.wait(lambda m: True, 10.0, "the idle setpoint stream")
        yield r


def test_malformed_joint_states_are_counted_and_the_next_motion_runs(rig):
    JointState = T("sensor_msgs/msg/JointState")
    before = rig.health().malformed
    # more names than positions; a non-finite position; bytes that are not CDR at all
    rig.put_joint_states(JointState(header=codec.header(time.time()), name=list(JOINTS),
                                    position=np.zeros(3), velocity=np.zeros(0), effort=np.zeros(0)))
    rig.put_joint_states(JointState(header=codec.header(time.time()), name=["slew", "main_boom"],
                                    position=np.array([math.nan, 1.0]), velocity=np.zeros(0),
                                    effort=np.zeros(0)))
    rig.zs.put(keys.lookup("joint_states").expr, b"\x00\x01\x00\x00garbage")
    health = procs.health_when(rig.zs, "trajectory", lambda h: h.malformed >= before + 3, timeout=10)
    assert health.malformed == before + 3 and health.errors == 0, health
    assert rig.trajectory.poll() is None
    # the next motion starts from where the crane really is, and runs to its end
    start = rig.slew()
    issued = time.monotonic()
    rig.look(0.4)
    plan = rig.plans.wait(lambda m: True, 5.0, "the look's planned trajectory", after=issued - 1.0)
    assert abs(plan.points[0].positions[SLEW] - start) < 0.02, (plan.points[0].positions, start)
    assert np.all(np.isfinite([p.positions for p in plan.points]))


def away(start: float) -> float:
    """A look goal 1 rad from `start` that is clear of the bunk (the look pose hits it below -0.8)."""
    return start + 1.0 if start < 0.5 else start - 1.0


def test_stop_request_stops_the_stream_and_the_crane_where_it_is(rig):
    start = rig.at_rest()
    goal = away(start)
    way = math.copysign(1.0, goal - start)
    rid = rig.request("look", goal)
    rig.statuses.wait(lambda m: m.request_id == rid and m.state == "running", 10.0, "the look running")
    wait_until(lambda: way * (rig.slew() - start) > 0.15, 10.0, "the crane turning")
    stop = rig.request("stop")
    stopped = rig.outcome(rid, 5.0)
    assert stopped.state == "failed" and f"stopped by request {stop}" in stopped.reason, stopped
    assert rig.outcome(stop, 5.0).state == "done"
    at = time.monotonic()
    time.sleep(1.0)
    after = rig.setpoints.since(at)
    assert len(after) >= 20, f"{len(after)} setpoints in 1 s after the stop"   # the stream goes on ...
    positions = np.array([m.position for m in after])
    assert np.ptp(positions, axis=0).max() < 1e-9, np.ptp(positions, axis=0)   # ... at one position
    assert np.all(np.array([m.velocity for m in after]) == 0.0)
    held = positions[-1][SLEW]
    # where the crane was when it stopped: not the goal, and not back at the start
    assert 0.15 < way * (held - start) < 0.9, (start, held, goal)
    rest = rig.at_rest()
    assert abs(rest - held) < 0.05, (rest, held)
    assert not [f for f in rig.faults.since(at) if f.code == "setpoint_jump"]


def test_estop_during_a_motion_fails_it_and_the_crane_stays_held(rig):
    start = rig.at_rest()
    goal = away(start)
    way = math.copysign(1.0, goal - start)
    rid = rig.request("look", goal)
    rig.statuses.wait(lambda m: m.request_id == rid and m.state == "running", 10.0, "the look running")
    # early in the motion: less than the trajectory's resync distance (0.25) from its start
    wait_until(lambda: way * (rig.slew() - start) > 0.04, 10.0, "the crane turning")
    engaged = time.monotonic()
    rig.put_estop(T("loader_msgs/msg/EStop")(header=codec.header(time.time()), engaged=True, reason="test"))
    rig.faults.wait(lambda f: f.code == "estop" and f.active, 5.0, "the e-stop fault", after=engaged)
    faulted = time.monotonic()
    # the motion's clock stops while the bridge holds: it fails once stalled past the tracking timeout
    failed = rig.outcome(rid, TRACKING_TIMEOUT_S + 6.0)
    ended = time.monotonic()
    assert failed.state == "failed" and "estop" in failed.reason, failed
    assert ended - engaged > TRACKING_TIMEOUT_S - 0.5, ended - engaged
    # while held: the setpoints stand still, and so does the crane
    during = np.array([m.position for m in rig.setpoints.since(faulted + 0.2)])
    assert len(during) >= 40 * (TRACKING_TIMEOUT_S - 1.0), len(during)
    assert np.ptp(during, axis=0).max() < 1e-9, np.ptp(during, axis=0)
    measured = [s for m in rig.states.since(faulted + 0.3) if (s := slew_of(m)) is not None]
    assert len(measured) > 20 and max(measured) - min(measured) < 0.005, measured[::20]
    # after the failure the stream holds that same setpoint, not the motion's start
    time.sleep(0.6)
    after = np.array([m.position for m in rig.setpoints.since(ended + 0.1)])
    assert len(after) >= 10 and np.abs(after - during[-1]).max() < 1e-9, (after[-1], during[-1])
    held = during[-1][SLEW]
    assert way * (held - start) > 0.03, (start, held)
    # reset: the crane takes up the held setpoint (a lag's worth from where it stopped)
    reset = time.monotonic()
    rig.put_estop(T("loader_msgs/msg/EStop")(header=codec.header(time.time()), engaged=False, reason="reset"))
    rig.faults.wait(lambda f: f.code == "estop" and not f.active, 5.0, "the e-stop reset", after=reset)
    rest = rig.at_rest()
    assert abs(rest - held) < 0.03 and way * (rest - start) > 0.03, (start, rest, held)
    assert not [f for f in rig.faults.since(reset) if f.code == "setpoint_jump"]
    rig.look(rest - 0.2 * way)   # and the next motion runs


def test_without_fresh_joint_states_a_motion_is_refused_not_streamed_blind(rig):
    rig.at_rest()
    rig.bridge.close()   # the CAN bridge stops (cleanly): no more joint_states
    gone = time.monotonic()
    time.sleep(1.2)      # past the trajectory's 1 s freshness limit
    assert not rig.states.since(gone + 0.3), "joint_states after the bridge stopped"
    asked = time.monotonic()
    rid = rig.request("look", 0.0)
    refused = rig.outcome(rid, 10.0)
    assert refused.state == "refused" and "no fresh joint_states" in refused.reason, refused
    assert time.monotonic() - asked > 4.0   # it waited for the bridge first (5 s)
    # nothing was planned or streamed: the idle stream goes on holding one position
    assert not rig.plans.since(asked)
    after = rig.setpoints.since(asked)
    assert len(after) >= 100, len(after)
    assert np.ptp(np.array([m.position for m in after]), axis=0).max() < 1e-9
    assert rig.trajectory.poll() is None
