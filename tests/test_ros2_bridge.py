"""The ROS 2 bridge: RIHS01 hashes against the ROS 2 distribution's, rmw_zenoh's key, token and
attachment grammar (ros2/rmw_zenoh docs/design.md), the checks on what ROS 2 sends, and the bridge as
a real process heard by a subscriber written from the design document alone."""
from __future__ import annotations

import os
import re
import struct
import subprocess
import sys
import time

import pytest
import zenoh

from runtime import config as cfg
from runtime.launcher import Stack
from runtime.session import open_session
from schemas import codec, keys, processes
from services.ros2_bridge import rmw
from services.ros2_bridge.bridge import Bridge, Refused
from services.ros2_bridge.settings import Settings
from tests import procs

T = codec.msgtype

# RIHS01 hashes as the ROS 2 distribution computes them (rosidl_generator_type_description):
# - std_msgs/String: rmw_zenoh docs/design.md ("0/chatter/std_msgs::msg::dds_::String_/RIHS01_df66...");
# - JointState, Image, Header, Time: rosidl-generated *__description.c files of micro-ROS in
#   hpmicro/hpm_sdk (middleware/microros/kilted/include/sensor_msgs/.../joint_state__description.c,
#   image__description.c, with the hashes of Time and Header they reference);
# - Clock, TFMessage, JointTrajectory, MarkerArray: the same values in `ros2 topic info --verbose`
#   output on Jazzy and in micro-ROS type tables quoted in several public repositories.
DISTRIBUTION = {
    "std_msgs/msg/String": "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    "std_msgs/msg/Header": "RIHS01_f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01",
    "builtin_interfaces/msg/Time": "RIHS01_b106235e25a4c5ed35098aa0a61a3ee9c9b18d197f398b0e4206cea9acf9c197",
    "sensor_msgs/msg/JointState": "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e",
    "sensor_msgs/msg/Image": "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47",
    "rosgraph_msgs/msg/Clock": "RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564",
    "tf2_msgs/msg/TFMessage": "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
    "trajectory_msgs/msg/JointTrajectory":
        "RIHS01_179b33eba59d676f6d967ac71fe35e7ca2f64b2f3928f4a018cec115e213796e",
    "visualization_msgs/msg/MarkerArray":
        "RIHS01_86cb8800b6fb05b5eff1abd7a56f62a5641d3ae9a1c29e78e67e704f1d067dcf",
}
# design.md's examples, verbatim
STRING_HASH = DISTRIBUTION["std_msgs/msg/String"]
DOC_NODE = "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
DOC_SUBSCRIPTION = ("@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/"
                    f"std_msgs::msg::dds_::String_/{STRING_HASH}/::,10:,:,:,,")
# the grammar of design.md, as patterns
DATA_KEY = re.compile(r"^(\d+)/((?:[^/]+/)+)([A-Za-z0-9_]+::(?:msg|srv)::dds_::[A-Za-z0-9_]+_)/(RIHS01_[0-9a-f]{64})$")
QOS = re.compile(r"^\d*:\d*:\d*,\d*:\d*,\d*:\d*,\d*:\d*,\d*,\d*$")
TOKEN = re.compile(r"^@ros2_lv/(\d+)/([0-9a-f]+)/(\d+)/(\d+)/(MP|MS|SS|SC)/([^/]+)/([^/]+)/([^/]+)/(%[^/]+)/"
                   r"([A-Za-z0-9_]+::(?:msg|srv)::dds_::[A-Za-z0-9_]+_)/(RIHS01_[0-9a-f]{64})/([^/]+)$")


# --- type hashes

@pytest.mark.parametrize("name", list(DISTRIBUTION))
def test_type_hashes_equal_the_distributions(name):
    assert codec.type_hash(name) == DISTRIBUTION[name]


def test_every_standard_type_we_publish_has_a_distribution_hash_checked():
    standard = {k.msgtype for k in keys.recorded_keys() if not k.msgtype.startswith("loader_msgs/")}
    assert standard <= set(DISTRIBUTION), f"add the distribution's hash of {sorted(standard - set(DISTRIBUTION))}"


def test_loader_msgs_hashes_follow_their_definitions():
    hashes = {codec.type_hash(f"loader_msgs/msg/{n}") for n in ("CycleCommand", "EStop", "Grasp", "LogArray")}
    assert len(hashes) == 4 and all(re.fullmatch(r"RIHS01_[0-9a-f]{64}", h) for h in hashes)
    # a field more is another type: the hash sees it (REP 2011 hashes names and types of fields)
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg
    store = get_typestore(Stores.ROS2_JAZZY)
    text = (codec.MSG_DIR / "EStop.msg").read_text()
    store.register(get_types_from_msg(text + "\nuint8 extra\n", "loader_msgs/msg/EStop"))
    assert store.hash_rihs01("loader_msgs/msg/EStop") != codec.type_hash("loader_msgs/msg/EStop")


# --- keys, tokens, attachment

def test_data_keys_follow_the_design_document():
    assert rmw.data_key(0, "/chatter", "std_msgs/msg/String") == \
        f"0/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    assert rmw.data_key(0, "/robot1/chatter", "std_msgs/msg/String") == \
        f"0/robot1/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    for key in keys.recorded_keys():
        expr = rmw.data_key(3, rmw.topic_name(key), key.msgtype)
        match = DATA_KEY.match(expr)
        assert match, expr
        assert match.group(1) == "3" and "/" + match.group(2).rstrip("/") == "/" + key.expr
        parsed = rmw.parse_data_key(expr)
        assert (parsed.topic, parsed.type_name) == ("/" + key.expr, rmw.dds_type_name(key.msgtype))
    with pytest.raises(rmw.WireError):
        rmw.parse_data_key("loader/cycle/control")


def test_tokens_follow_the_design_document():
    node = rmw.Node(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, "listener")
    assert node.token() == DOC_NODE
    assert node.endpoint_token(10, "MS", "/chatter", "std_msgs/msg/String", "::,10:,:,:,,") == DOC_SUBSCRIPTION
    ours = rmw.Node(0, "0123abcd", 0, "loader_bridge", namespace="/forest/unit1")
    token = ours.endpoint_token(4, "MP", "/loader/grasp/grasp", "loader_msgs/msg/Grasp", rmw.qos_keyexpr(7))
    match = TOKEN.match(token)
    assert match, token
    assert match.group(7) == "%forest%unit1" and match.group(9) == "%loader%grasp%grasp"
    assert match.group(12) == "1:2:1,7:,:,:,," and QOS.match(match.group(12))
    with pytest.raises(ValueError, match="entity kind"):
        ours.endpoint_token(1, "NN", "/x", "std_msgs/msg/String", "")


def test_attachment_is_33_bytes_as_the_design_document_lays_it_out():
    gid = bytes(range(16))
    data = rmw.Attachment(5, 1_700_000_000_123_456_789, gid).encode()
    assert len(data) == 33
    assert struct.unpack_from("<qqB", data) == (5, 1_700_000_000_123_456_789, 16) and data[17:] == gid
    assert rmw.Attachment.decode(data) == rmw.Attachment(5, 1_700_000_000_123_456_789, gid)
    for bad, why in ((None, "no attachment"), (data[:20], "20 bytes"), (data[:16] + b"\x08" + gid, "GID length 8")):
        with pytest.raises(rmw.WireError, match=why):
            rmw.Attachment.decode(bad)


# --- the bridge's checks (pure)

def _bridge():
    node = rmw.Node(0, "00ff", 0, "loader_bridge")
    return Bridge.create(node, ["loader/**"], [keys.lookup("cycle_control"), keys.lookup("estop")])


def _start():
    return bytes(codec.encode(T("loader_msgs/msg/CycleCommand")(header=codec.header(1.0), command="start", cycle=0)))


def test_bridge_puts_every_recorded_key_with_a_rising_sequence():
    bridge = _bridge()
    assert set(bridge.outlets) == {k.expr for k in keys.recorded_keys()}
    first = bridge.outbound("loader/grasp/grasp", 10)
    second = bridge.outbound("loader/grasp/grasp", 20)
    assert first[0] is second[0] and first[0].ros_key.startswith("0/loader/grasp/grasp/loader_msgs::msg::dds_::Grasp_/")
    assert [rmw.Attachment.decode(a).sequence for _, a in (first, second)] == [1, 2]
    assert bridge.outbound("loader/health/grasp", 30) is None and bridge.other == 1
    gids = {o.gid for o in bridge.outlets.values()}
    assert len(gids) == len(bridge.outlets)   # one GID per publisher
    tokens = bridge.tokens()
    assert tokens[0] == "@ros2_lv/0/00ff/0/0/NN/%/%/loader_bridge"
    assert all(TOKEN.match(t) for t in tokens[1:]) and len(tokens) == 1 + len(bridge.outlets) + 2


def test_bridge_refuses_a_sample_without_attachment_or_of_another_type():
    bridge = _bridge()
    inlet = bridge.inlets["cycle_control"]
    good = rmw.Attachment(1, 0, bytes(16)).encode()
    assert bridge.inbound("cycle_control", inlet.ros_key, _start(), good).name == "cycle_control"
    wrong_hash = inlet.ros_key.rsplit("/", 1)[0] + "/RIHS01_" + "0" * 64
    wrong_type = f"0/loader/cycle/control/std_msgs::msg::dds_::String_/{STRING_HASH}"
    cases = [(inlet.ros_key, _start(), None, "no attachment"),
             (wrong_hash, _start(), good, "RIHS01_0000"),
             (wrong_type, _start(), good, "String_"),
             (inlet.ros_key, b"\x00\x01\x00\x00\x01", good, "does not decode")]
    for ros_key, payload, attachment, why in cases:
        with pytest.raises(Refused, match=why):
            bridge.inbound("cycle_control", ros_key, payload, attachment)
    assert (bridge.received, bridge.refused) == (1, 4)


def test_settings_refuse_what_ros_2_would_not_take():
    for bad, why in (({"domain_id": 233}, "domain_id"), ({"node": "a/b"}, "node"),
                     ({"namespace": "forest"}, "namespace"), ({"depth": 0}, "depth")):
        with pytest.raises(ValueError, match=why):
            Settings(**bad)


# --- the bridge as a process

def _doc_subscriber(z, domain: int = 0):
    """A subscriber written from design.md alone: <domain>/<topic>/<type>/<hash>, 33-byte attachment."""
    got = []

    def on_sample(sample):
        parts = str(sample.key_expr).split("/")
        raw = sample.attachment.to_bytes() if sample.attachment is not None else b""
        if len(raw) != 33 or raw[16] != 16:
            return   # rmw_zenoh drops it
        sequence, stamp = struct.unpack("<qq", raw[:16])
        got.append({"topic": "/" + "/".join(parts[1:-2]), "type": parts[-2], "hash": parts[-1],
                    "sequence": sequence, "stamp": stamp, "gid": raw[17:], "payload": sample.payload.to_bytes()})
    return z.declare_subscriber(f"{domain}/loader/**", on_sample), got


def _wait(pred, timeout=10.0, what="it"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def _ros_put(z, key: str, payload: bytes, attachment: bytes | None):
    z.put(key, payload, attachment=attachment) if attachment is not None else z.put(key, payload)


def test_ros_2_hears_our_topics_and_the_bridge_refuses_what_it_must(zenoh_ns, wall_config):
    z = procs.session()
    try:
        sub, got = _doc_subscriber(z)
        _, controls = procs.typed_sub(z, "cycle_control")
        with procs.running("services.ros2_bridge", zsession=z):
            tokens = [str(r.ok.key_expr) for r in z.liveliness().get("@ros2_lv/0/**", timeout=2.0) if r.ok]
            assert any(t.endswith("/NN/%/%/loader_bridge") for t in tokens)
            grasp_token = [t for t in tokens if "/MP/" in t and "%loader%grasp%grasp/" in t]
            assert len(grasp_token) == 1 and TOKEN.match(grasp_token[0])
            # ours -> ROS 2
            grasp = T("loader_msgs/msg/Grasp")(header=codec.header(time.time(), "base_link"),
                                               position=T("geometry_msgs/msg/Point")(x=1.0, y=2.0, z=0.5),
                                               yaw=0.3, quality=0.9, image_x=150.0, image_y=150.0,
                                               image_angle=0.3, image_length=40.0, cluster_id=1, request_id=4)
            pub = procs.typed_pub(z, "grasp")
            pub.wait_matched()
            for _ in range(3):
                pub(grasp)
            _wait(lambda: len([g for g in got if g["topic"] == "/loader/grasp/grasp"]) >= 3, what="the grasps")
            heard = [g for g in got if g["topic"] == "/loader/grasp/grasp"]
            assert heard[0]["type"] == "loader_msgs::msg::dds_::Grasp_"
            assert heard[0]["hash"] == codec.type_hash("loader_msgs/msg/Grasp")
            assert [g["sequence"] for g in heard[:3]] == [1, 2, 3] and len({g["gid"] for g in heard}) == 1
            assert heard[0]["payload"] == bytes(codec.encode(grasp))
            assert abs(heard[0]["stamp"] / 1e9 - time.time()) < 5.0
            # ROS 2 -> ours: refused without attachment or with another hash, taken with both right
            control_key = rmw.data_key(0, "/loader/cycle/control", "loader_msgs/msg/CycleCommand")
            attachment = rmw.Attachment(1, time.time_ns(), b"\x07" * 16).encode()
            _ros_put(z, control_key, _start(), None)
            _ros_put(z, control_key.rsplit("/", 1)[0] + "/RIHS01_" + "1" * 64, _start(), attachment)
            procs.health_when(z, "ros2_bridge", lambda h: h.malformed == 2)
            assert controls.empty()
            _ros_put(z, control_key, _start(), attachment)
            assert procs.next_of(controls, what="the ROS 2 start").command == "start"
            health = procs.health_when(z, "ros2_bridge", lambda h: "received=1" in h.detail)
            assert "refused=2" in health.detail and health.malformed == 2
        sub.undeclare()
    finally:
        z.close()


def test_a_cycle_started_from_ros_2_runs(zenoh_ns, wall_config, tmp_path):
    procs.set_in_config(wall_config, "coordinator", "autostart = false",
                        f'state_file = "{tmp_path / "inventory.json"}"')
    z = procs.session()
    try:
        sub, got = _doc_subscriber(z)
        _, motions = procs.typed_sub(z, "motion_request")
        token = z.liveliness().declare_token(keys.lookup("alive").format(service="trajectory"))
        with procs.running("services.ros2_bridge", zsession=z), procs.running("services.coordinator", zsession=z):
            control_key = rmw.data_key(0, "/loader/cycle/control", "loader_msgs/msg/CycleCommand")
            ros = z.declare_publisher(control_key, congestion_control=zenoh.CongestionControl.BLOCK)
            _wait(lambda: ros.matching_status.matching, what="the bridge to subscribe")
            ros.put(_start(), attachment=rmw.Attachment(1, time.time_ns(), b"\x01" * 16).encode())
            assert procs.next_of(motions, lambda m: m.action == "look", what="the scan's look").request_id > 0
            # and ROS 2 sees the cycle's events
            def states():
                return [codec.decode(g["payload"], "loader_msgs/msg/CycleEvent").to_state
                        for g in list(got) if g["topic"] == "/loader/cycle/events"]
            _wait(lambda: "look" in states(), what="the cycle's look event on ROS 2")
        token.undeclare()
        sub.undeclare()
    finally:
        z.close()


def test_the_bridge_refuses_inbound_keys_it_may_not_put(zenoh_ns, wall_config):
    procs.set_in_config(wall_config, "ros2_bridge", 'inbound = ["cycle_control", "joint_setpoints"]')
    out = subprocess.run([sys.executable, "-m", "services.ros2_bridge"], cwd=procs.ROOT, capture_output=True,
                         text=True, timeout=60, env={**os.environ, "PYTHONPATH": str(procs.ROOT)})
    assert out.returncode == 2
    assert "[ros2_bridge] inbound ['joint_setpoints'] are not keys it may put" in out.stderr


def test_the_router_lets_a_ros_2_node_read_everything_and_put_only_cycle_control_and_the_estop(tmp_path, wall_config):
    """`--secure`: the router with the ACL of schemas/acl.py, the bridge its client as ros2_bridge, and a
    ROS 2 node's session as user ros2."""
    with Stack(profiles=["ros2"], only=["ros2_bridge"], config=str(wall_config), secure=True,
               log_dir=tmp_path / "logs", echo=lambda *_: None) as stack:
        def session_as(user: str):
            return open_session(cfg.zenoh_settings({}, "test", stack.router.client_env(user)))

        ros, operator = session_as("ros2"), session_as("operator")
        try:
            heard_by_operator: list[str] = []
            operator.declare_subscriber("*/loader/**", lambda s: heard_by_operator.append(str(s.key_expr)))
            _, controls = procs.typed_sub(operator, "cycle_control")
            sub, heard_by_ros = _doc_subscriber(ros)
            attachment = rmw.Attachment(1, time.time_ns(), b"\x02" * 16).encode()
            setpoints = rmw.data_key(0, "/loader/crane/setpoints", "sensor_msgs/msg/JointState")
            control = rmw.data_key(0, "/loader/cycle/control", "loader_msgs/msg/CycleCommand")
            time.sleep(1.0)   # the subscriptions reach the router
            ros.put(setpoints, b"\x00\x01\x00\x00", attachment=attachment)          # denied: not its key
            ros.put(keys.lookup("cycle_control").expr, _start())                    # denied: ours, not ROS 2's
            ros.put(control, _start(), attachment=attachment)                        # allowed
            assert procs.next_of(controls, what="the start through the bridge").command == "start"
            time.sleep(0.5)
            assert controls.empty(), "a ROS 2 node put loader/cycle/control directly"
            assert heard_by_operator == [control], heard_by_operator
            # and it reads what we publish: the operator's stop comes back to it as a ROS 2 topic
            stop = T("loader_msgs/msg/CycleCommand")(header=codec.header(2.0), command="stop", cycle=0)
            publisher = procs.typed_pub(operator, "cycle_control")
            publisher.wait_matched()
            publisher(stop)
            _wait(lambda: any(g["topic"] == "/loader/cycle/control" and g["payload"] == bytes(codec.encode(stop))
                              for g in heard_by_ros), what="our cycle control on the ROS 2 side")
            sub.undeclare()
        finally:
            ros.close()
            operator.close()


def test_the_ros_2_session_template_is_a_client_of_the_ros2_user():
    conf = zenoh.Config.from_file(str(procs.ROOT / "ros2" / "zenoh-session.json5"))
    assert conf.get_json("mode") == '"client"'
    assert conf.get_json("transport/auth/usrpwd/user") == '"ros2"'
    assert processes.ROS2_USER == "ros2" and "ros2" in processes.router_users()
