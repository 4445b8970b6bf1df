"""Every real service, as a real process over real Zenoh, fed payloads that do not decode.

For each key a service subscribes (read off its `svc.subscribe(...)` calls, settings included), the
test puts random bytes, valid messages of the key's type truncated or with bytes changed, and valid
messages of another type; only those that really fail `codec.decode(payload, key.msgtype)` are sent.
Per key, from the service's health counters before and after: messages_in rose by exactly what was
sent, malformed + dropped (latest-only inputs count replaced samples as dropped) rose by exactly
that, errors did not move, and the process lives and answers. Then one valid message still does
its work (an output arrives), so the test cannot pass with nothing routed.

The recorder and the Foxglove bridge subscribe loader/** raw (they never decode): every key of the
table, and one that is not in it, is fuzzed and must be counted the way each of them counts.
"""
from __future__ import annotations

import contextlib
import functools
import queue
import random
import re
import time
import uuid

import numpy as np
import pytest
import zenoh
from hypothesis import HealthCheck, given, settings

from schemas import codec, keys
from tests import fuzz_payloads as fp
from tests import procs
from tests.recording_helpers import config_with, wait_matched

T = codec.msgtype
PER_KIND = 12       # draws per kind of payload and key of a decoding service (~45 sent per key)
RAW_PER_KIND = 3    # per kind and key for the loader/** subscribers, which see every key
SLOW_OK = [HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.large_base_example]
UNKNOWN_KEY = "loader/fuzz/not_a_key"   # under loader/** but not in the key table


# --- counters and fuzzing

def counts(zsession, service: str, patience: float = 20.0) -> dict[str, int]:
    deadline = time.monotonic() + patience   # a loaded host may miss a query's 2 s: ask again
    health = procs.query_health(zsession, service)
    while health is None and time.monotonic() < deadline:
        health = procs.query_health(zsession, service)
    assert health is not None, f"{service} stopped answering its health query"
    out = {"in": health.messages_in, "out": health.messages_out, "malformed": health.malformed,
           "errors": health.errors}
    for item in health.detail.split():   # dropped=N, and the recorder's and bridge's own counters
        name, _, value = item.partition("=")
        if value.lstrip("-").isdigit():
            out[name] = int(value)
    return out


def delta(after: dict, before: dict) -> dict[str, int]:
    return {name: after[name] - before.get(name, 0) for name in after}


def settled(zsession, service: str, before: dict, done, timeout: float = 30.0) -> dict[str, int]:
    """The counters' rise since `before` once done(rise) holds (or at the timeout, to be asserted)."""
    deadline = time.monotonic() + timeout
    while True:
        rise = delta(counts(zsession, service), before)
        if done(rise) or time.monotonic() > deadline:
            return rise
        time.sleep(0.05)


def put_garbage(zsession, expr: str, msgtype: str, per_kind: int,
                every_kind: bool = True) -> tuple[zenoh.Publisher, list[bytes]]:
    """Put hypothesis' payloads of every kind that do not decode as msgtype on expr; returns what
    was sent (drawn per_kind times for each kind; what still decodes is not sent)."""
    pub = zsession.declare_publisher(expr, congestion_control=zenoh.CongestionControl.BLOCK)
    wait_matched(pub)
    sent: dict[str, list[bytes]] = {kind: [] for kind in fp.KINDS}
    for kind, strategy in fp.payloads(msgtype).items():

        @settings(max_examples=per_kind, deadline=None, database=None, suppress_health_check=SLOW_OK)
        @given(strategy)
        def send(payload):
            if fp.undecodable(payload, msgtype):
                pub.put(payload)
                sent[kind].append(payload)

        send()
    by_kind = {kind: len(p) for kind, p in sent.items()}
    assert all(by_kind.values()) if every_kind else any(by_kind.values()), \
        f"{expr}: no draw of some kind failed to decode as {msgtype}: {by_kind}"
    return pub, [p for kind in fp.KINDS for p in sent[kind]]


def fuzz(zsession, proc, service: str, name: str, counted: bool = True) -> int:
    """Fuzz one subscribed key of a decoding service; every payload counted, none fatal."""
    key = keys.lookup(name)
    before = counts(zsession, service)
    pub, sent = put_garbage(zsession, key.expr, key.msgtype, PER_KIND)
    n, arrived = len(sent), (len(sent) if counted else 0)
    rise = settled(zsession, service, before,
                   lambda r: r["in"] >= arrived and r["malformed"] + r.get("dropped", 0) >= n)
    pub.undeclare()
    where = f"{service} on {name}: {rise}"
    assert rise["in"] == arrived, where
    assert rise["malformed"] + rise.get("dropped", 0) == n, where
    assert rise["errors"] == 0, where
    assert proc.poll() is None, where
    return n


def fuzz_all(zsession, proc, service: str, names: list[str]) -> None:
    for name in names:
        fuzz(zsession, proc, service, name)


@contextlib.contextmanager
def running(module: str, *args: str, **kwargs):
    """procs.running, and afterwards: nothing the process wrote was a traceback."""
    kwargs.setdefault("timeout", 90)   # to be live: generous, for a loaded host
    with procs.running(module, *args, **kwargs) as proc:
        yield proc
    assert "Traceback" not in proc.output, f"{module} logged a traceback:\n{proc.output[-4000:]}"


def publisher(zsession, name: str):
    """A typed put that waits for the service's route first (puts before it would be lost)."""
    key = keys.lookup(name)
    pub = zsession.declare_publisher(key.expr, congestion_control=zenoh.CongestionControl.BLOCK)
    wait_matched(pub)
    return lambda msg: pub.put(codec.encode(msg).obj)


# a loaded host: up to 30 s for the answer to a valid message after the fuzz
next_of = functools.partial(procs.next_of, timeout=30.0, what="the answer to a valid message after the fuzz")


# --- valid messages for the positive controls

def joint_state(t: float, names: list[str], positions) -> object:
    return T("sensor_msgs/msg/JointState")(header=codec.header(t), name=list(names),
                                           position=np.asarray(positions, float),
                                           velocity=np.zeros(len(names)), effort=np.zeros(0))


def log_array(t: float, specs) -> object:
    """specs: (x, y, id); 2.5 m logs of 0.25 m lying along x."""
    return T("loader_msgs/msg/LogArray")(header=codec.header(t, "base_link"), logs=[
        T("loader_msgs/msg/Log")(id=i, pose=codec.pose((x, y, 0.125), (0.0, 0.0, 0.0, 1.0)), roll=0.0,
                                 pitch=0.0, yaw=0.0, length=2.5, diameter=0.25, confidence=0.9,
                                 visible_fraction=1.0) for x, y, i in specs])


def rgbd_frame(rgb, depth, camera, t: float):
    return T("loader_msgs/msg/RgbdFrame")(
        header=codec.header(t, "camera_optical_frame"), rgb=codec.image_from_array(rgb, "rgb8", t),
        depth=codec.image_from_array(depth, "32FC1", t),
        info=codec.camera_info(camera[0], camera[1], camera[2], camera[3], camera[4], camera[5], t))


# --- one case per service (and per setting that changes what it subscribes)

def case_perception(z, tmp_path, config):
    from tests.test_perception_logs import CAMERA, render_frame, truth_logs
    _sub, found = procs.typed_sub(z, "logs")
    with running("services.perception", "--config", str(config), zsession=z) as proc:
        fuzz_all(z, proc, "perception", ["joint_states", "crane_camera"])
        before = counts(z, "perception")
        send_joints = publisher(z, "joint_states")
        for k in range(5):
            send_joints(joint_state(9.8 + 0.1 * k, ["slew", "main_boom", "outer_boom", "telescope", "rotator"],
                                    [0.0, 1.1, -1.6, 0.13, 0.0]))
        settled(z, "perception", before, lambda r: r["in"] >= 5)   # inline: handled on arrival
        depth = render_frame(truth_logs([(4.5, 0.4, 0.12, 0.6, 2.6, 0.24)]))[0]
        camera = (CAMERA.width, CAMERA.height, CAMERA.fx, CAMERA.fy, CAMERA.cx, CAMERA.cy)
        publisher(z, "crane_camera")(rgbd_frame(np.zeros((*depth.shape, 3), np.uint8), depth, camera, 10.0))
        assert len(next_of(found).logs) == 1


def case_clustering_yard_map(z, tmp_path, config):
    assert 'source = "yard_map"' in config.read_text()   # as deployed
    _sub, clusters = procs.typed_sub(z, "clusters")
    with running("services.clustering", "--config", str(config), zsession=z) as proc:
        fuzz_all(z, proc, "clustering", ["yard_map"])
        logs = log_array(1.0, [(8.0, 0.0, 4), (3.0, 3.0, 5)])
        publisher(z, "yard_map")(T("loader_msgs/msg/YardMap")(
            header=logs.header, logs=logs.logs, left=[], left_reasons=[], sector_bearings=np.zeros(1),
            sector_seen=np.zeros(1), sector_clear=np.zeros(1, bool), area_clear=False))
        assert len(next_of(clusters).clusters) == 2


def case_clustering_logs_sim_clock(z, tmp_path, config):
    # each frame's logs instead of the yard map, and the plant's clock: every service subscribes
    # sim_clock then (inline, not counted as input, but a malformed one is counted as malformed)
    text = config.read_text().replace('source = "yard_map"', 'source = "logs"')
    config.write_text(re.sub(r'(?m)^(\[clock\]\n(?:#.*\n)*)source = "wall"', r'\1source = "sim"', text))
    assert 'source = "sim"' in config.read_text()
    _sub, clusters = procs.typed_sub(z, "clusters")
    with running("services.clustering", "--config", str(config), zsession=z) as proc:
        fuzz(z, proc, "clustering", "logs")
        fuzz(z, proc, "clustering", "sim_clock", counted=False)
        publisher(z, "logs")(log_array(1.0, [(8.0, 0.0, 0), (8.5, 0.5, 1), (3.0, 3.0, 2)]))
        assert len(next_of(clusters).clusters) == 2


def case_rendering(z, tmp_path, config):
    from tests.test_rendering_view import cluster_message
    _sub, depths = procs.typed_sub(z, "virtual_depth")
    with running("services.rendering", "--config", str(config), zsession=z) as proc:
        fuzz_all(z, proc, "rendering", ["target_cluster", "render_request"])
        cluster = cluster_message([(4.0, 0.5, 0.12, 0.5, 2.4, 0.24)], cluster_id=4)
        publisher(z, "render_request")(T("loader_msgs/msg/RenderRequest")(
            header=codec.header(2.0), request_id=7, cluster=cluster))
        msg = next_of(depths)
        assert (msg.request_id, msg.cluster_id) == (7, 4)


def case_grasp(z, tmp_path, config):
    from cameras import Cylinders, d435_depth, look_down_pose, quaternion_from_rotation, render_depth
    _sub, grasps = procs.typed_sub(z, "grasp")
    with running("services.grasp", "--config", str(config), zsession=z) as proc:
        fuzz_all(z, proc, "grasp", ["virtual_depth"])
        cam, centre, yaw = d435_depth(300, 300), np.array([5.0, 1.0, 0.15]), 0.6
        position, rotation = look_down_pose(centre, 3.0, yaw - 0.79)
        depth = render_depth(cam, position, rotation, Cylinders.from_rpy([centre], [[0, 0, yaw]], [2.5], [0.3]))
        frame = "virtual_camera_optical_frame"
        publisher(z, "virtual_depth")(T("loader_msgs/msg/VirtualDepth")(
            header=codec.header(1.0, "base_link"), depth=codec.image_from_array(depth, "32FC1", 1.0, frame),
            info=codec.camera_info(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy, 1.0, frame),
            camera_pose=codec.pose(position, quaternion_from_rotation(rotation)),
            cluster_id=9, view_index=0, view_count=1, request_id=41))
        assert next_of(grasps).request_id == 41


def case_counting(z, tmp_path, config):
    samples = np.load(procs.ROOT / "models" / "counting" / "samples.npz")
    _sub, states = procs.typed_sub(z, "grapple_state")
    with running("services.counting", "--config", str(config), zsession=z) as proc:
        fuzz_all(z, proc, "counting", ["grapple_camera"])
        depth = samples["depth"][0]
        h, w = depth.shape
        publisher(z, "grapple_camera")(rgbd_frame(samples["rgb"][0], depth,
                                                  (w, h, 100.0, 100.0, (w - 1) / 2, (h - 1) / 2), 10.0))
        assert codec.seconds(next_of(states).header.stamp) == pytest.approx(10.0)


def case_trajectory(z, tmp_path, config):
    from crane.description import ACTUATED_JOINTS
    _sub, statuses = procs.typed_sub(z, "motion_status")
    _sub2, setpoints = procs.typed_sub(z, "joint_setpoints")
    with running("services.trajectory", "--config", str(config), zsession=z) as proc:
        fuzz_all(z, proc, "trajectory", ["joint_states", "motion_request", "crane_faults"])
        grasp = T("loader_msgs/msg/Grasp")(
            header=codec.header(1.0), position=T("geometry_msgs/msg/Point")(x=4.0, y=0.0, z=0.2), yaw=0.0,
            quality=1.0, image_x=0.0, image_y=0.0, image_angle=0.0, image_length=0.0, cluster_id=0, request_id=5)
        publisher(z, "motion_request")(T("loader_msgs/msg/MotionRequest")(
            header=codec.header(1.0), request_id=5, action="dance", grasp=grasp, return_slew=0.0))
        refused = next_of(statuses)
        assert (refused.request_id, refused.state) == (5, "refused")
        # measured joints: it starts holding them, at its control rate
        publisher(z, "joint_states")(joint_state(1.0, list(ACTUATED_JOINTS), [0.0, 0.2, -1.0, 0.5, 0.0]))
        assert next_of(setpoints).position[1] == pytest.approx(0.2)


def case_can_bridge(z, tmp_path, config):
    # a multicast group and port of its own; no devices on it: live and subscribed is enough
    env = {"LOADER_CAN_CHANNEL": f"239.74.{random.randint(1, 254)}.{random.randint(1, 254)}",
           "LOADER_CAN_PORT": str(30000 + uuid.uuid4().int % 30000)}
    _sub, faults = procs.typed_sub(z, "crane_faults")
    with running("services.can_bridge", "--config", str(config), zsession=z, env=env) as proc:
        fuzz_all(z, proc, "can_bridge", ["joint_setpoints", "grapple_command", "estop"])
        publisher(z, "grapple_command")(T("loader_msgs/msg/GrappleCommand")(header=codec.header(1.0), command=2))
        publisher(z, "estop")(T("loader_msgs/msg/EStop")(header=codec.header(1.0), engaged=True, reason="fuzz"))
        assert next_of(faults, lambda f: f.code == "estop").active


def case_coordinator(z, tmp_path, config):
    procs.set_in_config(config, "coordinator", "autostart = false", f'state_file = "{tmp_path / "inventory.json"}"')
    _sub, events = procs.typed_sub(z, "cycle_events")
    with running("services.coordinator", "--config", str(config), zsession=z) as proc:
        fuzz_all(z, proc, "coordinator", ["logs", "clusters", "virtual_depth", "grasp", "motion_status",
                                          "grapple_state", "cycle_control", "joint_states"])
        publisher(z, "cycle_control")(T("loader_msgs/msg/CycleCommand")(
            header=codec.header(1.0), command="start", cycle=0))
        assert next_of(events).kind


def case_plant(z, tmp_path, config):
    # direct mode (no CAN): it follows joint_setpoints and grapple_command itself; no cameras
    config.write_text(re.sub(r"(?m)^(crane|grapple)_rate_hz = .*$", r"\1_rate_hz = 0.0", config.read_text()))
    _sub, joints = procs.typed_sub(z, "sim_truth_joints")
    with running("sim.plant", "--config", str(config), "--direct", service="plant", zsession=z) as proc:
        fuzz_all(z, proc, "plant", ["sim_command", "joint_setpoints", "grapple_command"])
        # a well-formed command that is none of open/close/hold is refused: it used to reach the
        # physics thread, whose exception ended it (the plant stayed live but stood still)
        before = counts(z, "plant")
        grapple = publisher(z, "grapple_command")
        grapple(T("loader_msgs/msg/GrappleCommand")(header=codec.header(1.0), command=7))
        rise = settled(z, "plant", before, lambda r: r["malformed"] >= 1)
        assert (rise["in"], rise["malformed"], rise["errors"]) == (1, 1, 0), rise
        grapple(T("loader_msgs/msg/GrappleCommand")(header=codec.header(1.0), command=2))
        # still stepping: it follows a setpoint
        publisher(z, "joint_setpoints")(joint_state(1.0, ["slew"], [0.05]))
        slew = lambda m: m.position[list(m.name).index("slew")]
        assert abs(slew(next_of(joints, lambda m: abs(slew(m) - 0.05) < 0.01)) - 0.05) < 0.01


def all_topic_keys() -> list[keys.Key]:
    return [k for k in keys.KEYS.values() if k.kind == "topic"]


def fuzz_every_key(z, proc, service: str, expect) -> dict[str, list[bytes]]:
    """loader/** subscribers: every topic key and one unknown key; expect(key or None, n) -> rise."""
    sent_by_key = {}
    for key in [*all_topic_keys(), None]:
        expr, msgtype = (key.expr, key.msgtype) if key else (UNKNOWN_KEY, "loader_msgs/msg/CycleCommand")
        before = counts(z, service)
        pub, sent = put_garbage(z, expr, msgtype, RAW_PER_KIND, every_kind=False)
        want = expect(key, len(sent))
        rise = settled(z, service, before, lambda r: all(r.get(k, 0) >= v for k, v in want.items()))
        pub.undeclare()
        got = {k: rise.get(k, 0) for k in want}
        assert got == want, f"{service} on {expr}: {rise}"
        assert rise["errors"] == 0 and proc.poll() is None, f"{service} on {expr}: {rise}"
        sent_by_key[expr] = sent
    return sent_by_key


def case_recorder(z, tmp_path, config):
    from runtime.recording import read
    out = tmp_path / "rec"
    config = config_with(config, tmp_path / "rec.toml", "recorder", directory=str(out))

    def expect(key, n):   # what it records is counted as received (its messages_in) and written
        if key is None:
            return {"in": 0, "ignored": n, "unrecorded": 0, "dropped": 0}
        if not key.recorded:
            return {"in": 0, "ignored": 0, "unrecorded": n, "dropped": 0}
        return {"in": n, "written": n, "ignored": 0, "unrecorded": 0, "dropped": 0, "write_errors": 0}

    with running("services.recorder", "--config", str(config), service="recorder", zsession=z) as proc:
        sent = fuzz_every_key(z, proc, "recorder", expect)
    # finished on SIGTERM: the garbage is in the file byte for byte, on its own key
    recorded = {}
    for msg in read(out):
        recorded.setdefault(msg.topic, []).append(msg.data)
    want = {k.expr: sorted(sent[k.expr]) for k in all_topic_keys() if k.recorded}
    assert {t: sorted(d) for t, d in recorded.items()} == want


def case_foxglove_bridge(z, tmp_path, config):
    config = config_with(config, tmp_path / "fox.toml", "foxglove_bridge", port=0)

    def expect(key, n):   # no client connected: a recorded key's channel has no sink
        channel = key is not None and key.recorded
        return {"in": n, "unwatched": n if channel else 0, "other": 0 if channel else n, "forwarded": 0}

    with running("services.foxglove_bridge", "--config", str(config), service="foxglove_bridge",
                 zsession=z) as proc:
        fuzz_every_key(z, proc, "foxglove_bridge", expect)


def case_ros2_bridge(z, tmp_path, config):
    from services.ros2_bridge import rmw

    def expect(key, n):   # ours: republished unread where the key is recorded, else not bridged
        bridged = key is not None and key.recorded
        return {"in": n, "forwarded": n if bridged else 0, "other": 0 if bridged else n}

    with running("services.ros2_bridge", "--config", str(config), service="ros2_bridge", zsession=z) as proc:
        fuzz_every_key(z, proc, "ros2_bridge", expect)
        # ROS 2's side: garbage on the topics it takes in, without an attachment and then with one
        for name in ("cycle_control", "estop"):
            key = keys.lookup(name)
            ros_key = rmw.data_key(0, rmw.topic_name(key), key.msgtype)
            before = counts(z, "ros2_bridge")
            pub, sent = put_garbage(z, ros_key, key.msgtype, RAW_PER_KIND, every_kind=False)
            attachment = rmw.Attachment(1, 0, bytes(16)).encode()
            for payload in sent:
                pub.put(payload, attachment=attachment)
            want = {"malformed": 2 * len(sent), "refused": 2 * len(sent), "received": 0}
            rise = settled(z, "ros2_bridge", before, lambda r: r["malformed"] >= want["malformed"])
            pub.undeclare()
            assert {k: rise.get(k, 0) for k in want} == want, rise
            assert rise["errors"] == 0 and proc.poll() is None


def case_viz(z, tmp_path, config):
    from crane.description import ACTUATED_JOINTS
    _sub, tfs = procs.typed_sub(z, "tf")
    with running("services.viz", "--config", str(config), zsession=z) as proc:
        fuzz_all(z, proc, "viz", ["joint_states", "logs", "yard_map", "clusters", "grasp"])
        publisher(z, "joint_states")(joint_state(1.0, list(ACTUATED_JOINTS), [0.0, 0.2, -1.0, 0.5, 0.0]))
        assert len(next_of(tfs).transforms) > 5


CASES = [case_perception, case_clustering_yard_map, case_clustering_logs_sim_clock, case_rendering,
         case_grasp, case_counting, case_trajectory, case_can_bridge, case_coordinator, case_recorder,
         case_foxglove_bridge, case_ros2_bridge, case_plant, case_viz]


@pytest.mark.slow
@pytest.mark.parametrize("case", CASES, ids=[c.__name__.removeprefix("case_") for c in CASES])
def test_service_counts_undecodable_payloads_and_lives(case, zenoh_ns, wall_config, tmp_path):
    z = procs.session()
    try:
        case(z, tmp_path, wall_config)
    finally:
        z.close()


def test_every_process_of_the_table_is_fuzzed():
    from schemas.processes import PROCESSES
    fuzzed = {c.__name__.removeprefix("case_").split("_yard_map")[0].split("_logs_sim_clock")[0] for c in CASES}
    assert set(PROCESSES) == fuzzed
