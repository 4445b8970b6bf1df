"""Recordings meet MCAP's `ros2` profile, so ROS 2 bag tools (`ros2 bag play/info`) take them.

The profile, as the MCAP specification appendix states it ("Well-known profiles", ROS2;
https://mcap.dev/spec/registry, from
https://github.com/foxglove/mcap/blob/main/docs/specification/appendix.md):

    The `ros2` profile describes how to create MCAP files for ROS 2.
    Header
    - `profile`: MUST contain `ros2`
    Channel
    - `message_encoding`: MUST contain `cdr`
    - `metadata`:
      - `offered_qos_profiles` (required, string)
    Schema
    - `encoding`: MUST contain either `ros2msg` or `ros2idl`

and, of the `ros2msg` schema encoding, the same appendix:

    - `name`: A valid package resource name, e.g. `sensor_msgs/msg/PointCloud2`.
    - `encoding`: `ros2msg`

The string is what rosbag2 reads back (rosbag2_storage_mcap puts the channel's
`offered_qos_profiles` entry in the topic metadata): a YAML sequence of QoS profiles, each a map
written by rosbag2_storage/src/rosbag2_storage/qos.cpp (https://github.com/ros2/rosbag2), keys
history, depth, reliability, durability, deadline, lifespan, liveliness,
liveliness_lease_duration, avoid_ros_namespace_conventions; from metadata version 9 (Jazzy) the
policies by the names of rmw's rmw_qos_*_policy_to_str ("keep_last", "reliable", "volatile",
"system_default", ...), each duration an rmw_time_t as {sec, nsec} ({0, 0}: unspecified;
RMW_DURATION_INFINITE is {9223372036, 854775807}). Topics are ROS names: absolute, '/'-separated
tokens of letters, digits and underscores that do not start with a digit
(https://design.ros2.org/articles/topic_and_service_names.html).
"""
import re
import shutil
from pathlib import Path

import yaml
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosDurability, QosHistory, QosLiveliness, QosReliability

from runtime.recording import read, recover
from schemas import keys
from services.recorder.recorder import Recorder
from services.recorder.settings import Settings
from tests.recording_helpers import command, depth_image, encoded

OLD_STYLE = Path(__file__).resolve().parents[1] / "recordings" / "echo" / "echo.mcap"   # committed before topics had their '/'

QOS_KEYS = {"history", "depth", "reliability", "durability", "deadline", "lifespan", "liveliness",
            "liveliness_lease_duration", "avoid_ros_namespace_conventions"}
POLICY_NAMES = {   # rmw/src/qos_string_conversions.c
    "history": {"system_default", "keep_last", "keep_all"},
    "reliability": {"system_default", "reliable", "best_effort", "best_available"},
    "durability": {"system_default", "transient_local", "volatile", "best_available"},
    "liveliness": {"system_default", "automatic", "manual_by_topic", "best_available"},
}
# rmw_qos_profile_default, as rosbag2 (metadata version 9) serialises it
EXPECTED_QOS = [{
    "history": "keep_last", "depth": 10, "reliability": "reliable", "durability": "volatile",
    "deadline": {"sec": 0, "nsec": 0}, "lifespan": {"sec": 0, "nsec": 0},
    "liveliness": "system_default", "liveliness_lease_duration": {"sec": 0, "nsec": 0},
    "avoid_ros_namespace_conventions": False,
}]
ROS_TOPIC = re.compile(r"(/[A-Za-z_][A-Za-z0-9_]*)+")
ROS2MSG_NAME = re.compile(r"[a-z][a-z0-9_]*/msg/[A-Z][A-Za-z0-9]*")


def check_qos(text):
    """offered_qos_profiles parsed as rosbag2 would: a YAML list of complete, valid profiles."""
    profiles = yaml.safe_load(text)
    assert isinstance(profiles, list) and profiles
    for profile in profiles:
        assert set(profile) == QOS_KEYS, profile
        for policy, names in POLICY_NAMES.items():
            assert profile[policy] in names, (policy, profile[policy])
        assert type(profile["depth"]) is int and (profile["depth"] > 0 or profile["history"] != "keep_last")
        for duration in ("deadline", "lifespan", "liveliness_lease_duration"):
            assert set(profile[duration]) == {"sec", "nsec"}, profile[duration]
            sec, nsec = profile[duration]["sec"], profile[duration]["nsec"]
            assert type(sec) is int and type(nsec) is int and sec >= 0 and 0 <= nsec < 1_000_000_000
        assert type(profile["avoid_ros_namespace_conventions"]) is bool
    return profiles


def check_ros2_profile(path):
    """Every requirement of the profile on one file; returns {channel topic: schema name}."""
    with open(path, "rb") as fh:
        reader = make_reader(fh, validate_crcs=True)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
    assert summary.channels
    topics = {}
    for channel in summary.channels.values():
        assert channel.message_encoding == "cdr"
        assert ROS_TOPIC.fullmatch(channel.topic), channel.topic
        assert isinstance(channel.metadata.get("offered_qos_profiles"), str), channel.metadata
        assert check_qos(channel.metadata["offered_qos_profiles"]) == EXPECTED_QOS
        schema = summary.schemas[channel.schema_id]
        assert schema.encoding == "ros2msg" and ROS2MSG_NAME.fullmatch(schema.name), schema
        assert schema.data
        topics[channel.topic] = schema.name
    return topics


def record(directory, samples):
    """Write samples [(key expression, payload)] through the recorder service's code path."""
    recorder = Recorder(Settings(), str(directory))
    for expr, payload in samples:
        recorder.on_sample(expr, lambda payload=payload: payload)
    recorder.close()
    assert recorder.counts.written == len(samples) and not recorder.failure
    return sorted(directory.glob("*.mcap"))


SAMPLES = [(keys.lookup("cycle_command").expr, encoded(command("start", 1, 10.0))),
           (keys.lookup("grasp_quality").expr, encoded(depth_image(1, 10.5))),
           (keys.lookup("cycle_command").expr, encoded(command("stop", 2, 11.0)))]


def test_recorder_files_meet_the_ros2_profile_under_ros_topic_names(tmp_path):
    files = record(tmp_path / "rec", SAMPLES)
    assert len(files) == 1
    assert check_ros2_profile(files[0]) == {"/loader/cycle/command": "loader_msgs/msg/CycleCommand",
                                            "/loader/grasp/quality": "sensor_msgs/msg/Image"}
    # the rest of the code gets key expressions back, and filters by them
    assert [(m.topic, m.data) for m in read(files[0])] == SAMPLES
    assert [m.data for m in read(files[0], ["loader/cycle/**"])] == [SAMPLES[0][1], SAMPLES[2][1]]


def test_an_independent_rosbag2_reader_takes_the_topics_types_and_qos(tmp_path):
    files = record(tmp_path / "rec", SAMPLES)
    with AnyReader(files) as reader:   # rosbags: its own MCAP and QoS parsing
        connections = {c.topic: c for c in reader.connections}
        assert {t: c.msgtype for t, c in connections.items()} == {
            "/loader/cycle/command": "loader_msgs/msg/CycleCommand",
            "/loader/grasp/quality": "sensor_msgs/msg/Image"}
        for connection in connections.values():
            (qos,) = connection.ext.offered_qos_profiles
            assert (qos.history, qos.depth, qos.reliability, qos.durability, qos.liveliness) == (
                QosHistory.KEEP_LAST, 10, QosReliability.RELIABLE, QosDurability.VOLATILE,
                QosLiveliness.SYSTEM_DEFAULT)
        assert [raw for _, _, raw in reader.messages()] == [p for _, p in SAMPLES]


def test_an_old_recording_reads_with_key_expressions_and_recovers_into_the_profile(tmp_path):
    with open(OLD_STYLE, "rb") as fh:
        old = make_reader(fh).get_summary().channels.values()
    assert {c.topic for c in old} == {"loader/cycle/command", "loader/cycle/events"}
    assert all(c.metadata == {} for c in old)
    messages = list(read(OLD_STYLE))
    assert {m.topic for m in messages} == {"loader/cycle/command", "loader/cycle/events"}
    assert [m.topic for m in read(OLD_STYLE, ["loader/cycle/command"])] == ["loader/cycle/command"] * 6
    # a directory with an old and a new file reads as one recording of key expressions
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    shutil.copy(OLD_STYLE, mixed / "a_old.mcap")
    shutil.move(record(tmp_path / "rec", SAMPLES)[0], mixed / "b_new.mcap")
    assert [(m.topic, m.data) for m in read(mixed)] == [(m.topic, m.data) for m in messages] + SAMPLES
    # recover rewrites an old file's channels under their ROS names
    result = recover(OLD_STYLE, tmp_path / "recovered.mcap")
    assert result.chunks_ok and result.messages == len(messages)
    assert set(check_ros2_profile(tmp_path / "recovered.mcap")) == {"/loader/cycle/command",
                                                                    "/loader/cycle/events"}
    assert [(m.topic, m.data) for m in read(tmp_path / "recovered.mcap")] == [(m.topic, m.data)
                                                                              for m in messages]
