"""The recorder: MCAP that independent readers decode, kill -9 recovery, rotation, bad input."""
import os
import subprocess
import sys
import time

import pytest
import zenoh
from hypothesis import given, settings, strategies as st
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from runtime.recording import McapWriter, read, recover
from schemas import codec, keys
from tests import procs
from tests.recording_helpers import (command, config_with, depth_image, encoded, health_detail, wait_detail,
                                     wait_matched)


def decoded_with_mcap_ros2(path):
    """(topic, log_time, publish_time, raw bytes, decoded) through the mcap packages only."""
    with open(path, "rb") as fh:
        reader = make_reader(fh, validate_crcs=True, decoder_factories=[DecoderFactory()])
        return [(c.topic, m.log_time, m.publish_time, m.data, d)
                for _, c, m, d in reader.iter_decoded_messages(log_time_order=False)]


def write_commands(path, count, close_every=None, chunk_size=1 << 20):
    """A file of `count` cycle commands; returns payloads and (file size, messages) at each chunk end."""
    writer = McapWriter(path, chunk_size=chunk_size)
    key = keys.lookup("cycle_command")
    channel = writer.key_channel(key, key.expr)
    payloads, boundaries = [], [(writer.size, 0)]
    for i in range(count):
        payloads.append(encoded(command(f"cmd{i}", i, 50.0 + i)))
        writer.add_message(channel, 1_000 + i, 50_000_000_000 + i * 1_000_000_000, payloads[-1])
        if close_every and (i + 1) % close_every == 0:
            writer.close_chunk()
            boundaries.append((writer.size, i + 1))
    writer.finish()
    return payloads, boundaries


def test_writer_output_decodes_with_independent_readers(tmp_path):
    path = tmp_path / "w.mcap"
    payloads, _ = write_commands(path, 40, close_every=7)
    got = decoded_with_mcap_ros2(path)
    assert [g[3] for g in got] == payloads
    assert [g[4].command for g in got] == [f"cmd{i}" for i in range(40)]
    assert got[5][2] == 55_000_000_000 and got[5][1] == 1_005
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary.statistics.message_count == 40 and summary.statistics.chunk_count == 6
    assert summary.schemas[1].encoding == "ros2msg" and summary.channels[1].message_encoding == "cdr"
    assert summary.channels[1].topic == "/loader/cycle/command"   # the ROS name (test_mcap_ros2_profile.py)
    assert summary.schemas[1].data.decode() == codec.schema_text("loader_msgs/msg/CycleCommand")
    assert {c.compression for c in summary.chunk_indexes} == {"zstd"}


@settings(max_examples=25, deadline=None)
@given(st.floats(0.0, 1.0))
def test_recover_keeps_every_complete_chunk(tmp_path_factory, fraction):
    folder = tmp_path_factory.mktemp("recover")
    payloads, boundaries = write_commands(folder / "full.mcap", 60, close_every=9)
    data = (folder / "full.mcap").read_bytes()
    with open(folder / "full.mcap", "rb") as fh:
        chunk_ends = [c.chunk_start_offset + c.chunk_length for c in make_reader(fh).get_summary().chunk_indexes]
    cut = int(fraction * boundaries[-1][0])   # anywhere in the data section, as after a kill -9
    (folder / "torn.mcap").write_bytes(data[:cut])
    result = recover(folder / "torn.mcap", folder / "fixed.mcap")
    # chunk k holds messages boundaries[k][1] .. boundaries[k+1][1]
    expected = max([0] + [boundaries[k + 1][1] for k, end in enumerate(chunk_ends) if end <= cut])
    assert result.messages == expected and not result.chunks_ok
    assert [m.data for m in read(folder / "fixed.mcap")] == payloads[:expected]


def test_recover_of_a_complete_file_keeps_everything(tmp_path):
    payloads, _ = write_commands(tmp_path / "a.mcap", 10, close_every=4)
    result = recover(tmp_path / "a.mcap", tmp_path / "b.mcap")
    assert result.chunks_ok and result.messages == 10
    assert [m.data for m in read(tmp_path / "b.mcap")] == payloads


def start_recorder(tmp_path, wall_config, check_exit=True, **recorder_settings):
    out = tmp_path / "rec"
    config = config_with(wall_config, tmp_path / "rec.toml", "recorder", directory=str(out),
                         **recorder_settings)
    return out, procs.running("services.recorder", "--config", str(config), service="recorder",
                              check_exit=check_exit)


def test_recorder_writes_payloads_as_received_and_counts_what_it_ignores(tmp_path, zenoh_ns, wall_config):
    out, recorder = start_recorder(tmp_path, wall_config)
    z = procs.session()
    try:
        with recorder as proc:
            cmd_pub = z.declare_publisher(keys.lookup("cycle_command").expr, congestion_control=zenoh.CongestionControl.BLOCK)
            image_pub = z.declare_publisher(keys.lookup("grasp_quality").expr,
                                     congestion_control=zenoh.CongestionControl.BLOCK)
            stray = z.declare_publisher("loader/not/in/the/table", congestion_control=zenoh.CongestionControl.BLOCK)
            unrecorded = z.declare_publisher(keys.lookup("sim_truth_segmentation").expr, congestion_control=zenoh.CongestionControl.BLOCK)
            for pub in (cmd_pub, image_pub, stray, unrecorded):
                wait_matched(pub)
            sent = []
            for i in range(5):
                sent.append(("loader/cycle/command", encoded(command("start", i, 10.0 + i))))
                cmd_pub.put(sent[-1][1])
                sent.append(("loader/grasp/quality", encoded(depth_image(i, 10.5 + i))))  # ~300 KB: SHM
                image_pub.put(sent[-1][1])
            garbage = b"\x07not cdr at all"
            cmd_pub.put(garbage)   # recorded as received: the recorder never decodes
            sent.append(("loader/cycle/command", garbage))
            stray.put(b"x")
            unrecorded.put(encoded(depth_image(9, 1.0)))
            detail = wait_detail(z, "recorder", "written", len(sent))
            assert detail["written"] == str(len(sent)) and detail["dropped"] == "0", detail
            # the stray and the unrecorded key are counted as they arrive, maybe after the rest
            wait_detail(z, "recorder", "ignored", 1)
            detail = wait_detail(z, "recorder", "unrecorded", 1)
            assert detail["ignored"] == "1" and detail["unrecorded"] == "1", detail
            assert proc.poll() is None
        files = sorted(out.glob("*.mcap"))
        assert len(files) == 1
        messages = list(read(files[0]))
        assert [(m.topic, m.data) for m in messages] == sent
        stamps = [m.publish_time for m in messages if m.topic == "loader/cycle/command"][:5]
        assert stamps == [int((10.0 + i) * 1e9) for i in range(5)]   # header stamps
        assert messages[-1].publish_time == messages[-1].log_time      # no stamp in garbage
        assert all(abs(m.log_time - time.time_ns()) < 60e9 for m in messages)
    finally:
        z.close()


def test_kill_9_then_recover_keeps_every_chunk_written(tmp_path, zenoh_ns, wall_config):
    out, recorder = start_recorder(tmp_path, wall_config, check_exit=False, chunk_max_age_s=0.2)
    z = procs.session()
    try:
        with recorder as proc:
            pub = z.declare_publisher(keys.lookup("grasp_quality").expr,
                                     congestion_control=zenoh.CongestionControl.BLOCK)
            wait_matched(pub)
            sent = [encoded(depth_image(i, float(i))) for i in range(12)]
            for payload in sent:
                pub.put(payload)
            wait_detail(z, "recorder", "written", len(sent))
            deadline = time.monotonic() + 15   # past chunk_max_age_s the last chunk goes to disk
            while int(health_detail(z, "recorder")["open_chunk_bytes"]) and time.monotonic() < deadline:
                time.sleep(0.1)
            proc.kill()
            proc.wait()
    finally:
        z.close()
    torn = sorted(out.glob("*.mcap"))[0]
    with pytest.raises(Exception):
        with open(torn, "rb") as fh:
            make_reader(fh).get_summary()   # no footer: seeking readers refuse it
    result = subprocess.run([sys.executable, "-m", "runtime.recording", "recover", str(torn),
                             str(tmp_path / "fixed.mcap")], cwd=procs.ROOT, capture_output=True,
                            text=True, timeout=60, env=dict(os.environ, PYTHONPATH=str(procs.ROOT)))
    assert result.returncode == 0, result.stderr
    assert f"recovered {len(sent)} messages" in result.stdout
    assert [m[3] for m in decoded_with_mcap_ros2(tmp_path / "fixed.mcap")] == sent


def test_recorder_rotates_by_size_and_every_file_is_finished(tmp_path, zenoh_ns, wall_config):
    out, recorder = start_recorder(tmp_path, wall_config, rotate_mib=0.5)
    z = procs.session()
    try:
        with recorder:
            pub = z.declare_publisher(keys.lookup("grasp_quality").expr,
                                     congestion_control=zenoh.CongestionControl.BLOCK)
            wait_matched(pub)
            sent = [encoded(depth_image(i, float(i))) for i in range(8)]   # 8 x 300 KB
            for payload in sent:
                pub.put(payload)
            detail = wait_detail(z, "recorder", "written", len(sent))
            assert int(detail["files"]) >= 4
    finally:
        z.close()
    files = sorted(out.glob("*.mcap"))
    assert len(files) >= 4 and all(f.stat().st_size < 2 << 20 for f in files)
    per_file = [len(decoded_with_mcap_ros2(f)) for f in files]   # every file has its footer
    assert sum(per_file) == len(sent)
    assert [m.data for m in read(out)] == sent     # a directory reads as one recording, in order
