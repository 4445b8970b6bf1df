"""Record -> replay -> record again, between real processes over real Zenoh: payloads byte-identical,
recorded pacing kept (scaled by --speed), key filters applied."""
import os
import subprocess
import sys
import time
import uuid

import numpy as np

from runtime.recording import read
from runtime.session import declare_key_publisher
from schemas import keys
from tests import procs
from tests.recording_helpers import command, config_with, depth_image, encoded, wait_detail, wait_matched


def record(tmp_path, wall_config, name, expected, action):
    """Run a recorder into tmp_path/name while action(session) runs; returns its messages."""
    out = tmp_path / name
    config = config_with(wall_config, tmp_path / f"{name}.toml", "recorder", directory=str(out))
    z = procs.session()
    try:
        with procs.running("services.recorder", "--config", str(config), service="recorder", zsession=z):
            action(z)
            detail = wait_detail(z, "recorder", "written", expected)
            assert int(detail["written"]) == expected and detail["dropped"] == "0", detail
    finally:
        z.close()
    return list(read(out))


def replay_cli(path, *args):
    result = subprocess.run([sys.executable, "-m", "runtime.recording", "replay", str(path), *args],
                            cwd=procs.ROOT, capture_output=True, text=True, timeout=60,
                            env=dict(os.environ, PYTHONPATH=str(procs.ROOT)))
    assert result.returncode == 0, result.stderr
    return result.stdout


def test_record_replay_round_trip_is_byte_identical(tmp_path, wall_config, monkeypatch, zenoh_ns):
    def publish(z):
        # the recorded pacing is 0.3 s a pair, long beside a loaded host's scheduling delays
        pubs = {n: declare_key_publisher(z, keys.lookup(n)) for n in ("cycle_command", "grasp_quality")}
        for pub in pubs.values():
            wait_matched(pub)
        for i in range(6):
            pubs["cycle_command"].put(encoded(command("start", i, 100.0 + i)))
            pubs["grasp_quality"].put(encoded(depth_image(i, 100.0 + i)))   # ~300 KB, shared memory
            time.sleep(0.3)

    original = record(tmp_path, wall_config, "first", 12, publish)
    source = sorted((tmp_path / "first").glob("*.mcap"))[0]

    monkeypatch.setenv("LOADER_ZENOH_NAMESPACE", f"test-{uuid.uuid4().hex[:10]}")
    replayed = record(tmp_path, wall_config, "second", 12, lambda z: replay_cli(source, "--speed", "2"))
    assert [(m.topic, m.data) for m in replayed] == [(m.topic, m.data) for m in original]
    assert [m.publish_time for m in replayed] == [m.publish_time for m in original]  # header stamps
    span = lambda ms: (ms[-1].log_time - ms[0].log_time) / 1e9
    # half the recorded time (1.5 s -> 0.75 s); the replay sleeps to its schedule, so it is never
    # early, and a late put is caught up by the next one
    assert 0.35 * span(original) < span(replayed) < 0.75 * span(original)

    monkeypatch.setenv("LOADER_ZENOH_NAMESPACE", f"test-{uuid.uuid4().hex[:10]}")
    filtered = record(tmp_path, wall_config, "third", 6,
                      lambda z: replay_cli(source, "--fast", "--keys", "loader/cycle/**"))
    assert [m.data for m in filtered] == [m.data for m in original if m.topic == "loader/cycle/command"]
    assert np.ptp([m.log_time for m in filtered]) / 1e9 < span(original) / 2   # no pacing with --fast


def test_replay_refuses_an_unfinished_file_with_advice(tmp_path):
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(b"\x89MCAP0\r\n" + b"\x01" * 40)
    result = subprocess.run([sys.executable, "-m", "runtime.recording", "replay", str(torn)],
                            cwd=procs.ROOT, capture_output=True, text=True, timeout=60,
                            env=dict(os.environ, PYTHONPATH=str(procs.ROOT)))
    assert result.returncode == 2 and "recover" in result.stderr
