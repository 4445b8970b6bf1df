"""The Foxglove bridge, as a real process: a WebSocket client (the `websockets` package, speaking the
Foxglove protocol) sees one channel per recorded key with its ros2msg schema, subscribes, and
receives the CDR payload exactly as it was put on Zenoh."""
import asyncio
import json
import os
import socket
import struct
import subprocess
import sys
import time

import websockets   # the test client (pip install websockets); the bridge itself needs only foxglove-sdk
import zenoh

from schemas import codec, keys
from services.foxglove_bridge.bridge import channel_specs
from tests import procs
from tests.recording_helpers import command, config_with, encoded, health_detail, wait_matched


async def advertised_and_one_message(port, topic, publish):
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"],
                                  max_size=None) as ws:
        channels, info = {}, None
        want = len(channel_specs(["loader/**"]))
        while len(channels) < want:
            msg = json.loads(await asyncio.wait_for(ws.recv(), 10))
            if msg["op"] == "serverInfo":
                info = msg
            elif msg["op"] == "advertise":
                channels.update({c["topic"]: c for c in msg["channels"]})
        await ws.send(json.dumps({"op": "subscribe",
                                  "subscriptions": [{"id": 7, "channelId": channels[topic]["id"]}]}))
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:     # until the bridge has seen our subscription
            publish()
            try:
                frame = await asyncio.wait_for(ws.recv(), 0.2)
            except asyncio.TimeoutError:
                continue
            if isinstance(frame, bytes) and frame[0] == 0x01:   # messageData
                subscription, _log_time = struct.unpack_from("<IQ", frame, 1)
                return info, channels, subscription, frame[13:]
        raise TimeoutError("no message from the bridge")


def test_bridge_advertises_recorded_keys_and_forwards_raw_cdr(tmp_path, zenoh_ns, wall_config):
    config = config_with(wall_config, tmp_path / "fox.toml", "foxglove_bridge", port=0)
    z = procs.session()
    try:
        with procs.running("services.foxglove_bridge", "--config", str(config), service="foxglove_bridge",
                           zsession=z):
            port = int(health_detail(z, "foxglove_bridge")["port"])
            pub = z.declare_publisher(keys.lookup("cycle_command").expr, congestion_control=zenoh.CongestionControl.BLOCK)
            wait_matched(pub)
            payload = encoded(command("start", 3, 12.5))
            info, channels, subscription, data = asyncio.run(
                advertised_and_one_message(port, "loader/cycle/command", lambda: pub.put(payload)))
            assert int(health_detail(z, "foxglove_bridge")["forwarded"]) >= 1
    finally:
        z.close()
    assert info["name"] == "loader"
    recorded = {k.expr: k for k in keys.recorded_keys()}
    assert set(channels) == set(recorded)
    for topic, channel in channels.items():
        assert channel["encoding"] == "cdr" and channel["schemaEncoding"] == "ros2msg"
        assert channel["schemaName"] == recorded[topic].msgtype
        assert channel["schema"] == codec.schema_text(recorded[topic].msgtype)
    assert subscription == 7 and data == payload


def test_bridge_refuses_a_port_in_use(tmp_path, zenoh_ns, wall_config):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        config = config_with(wall_config, tmp_path / "fox.toml", "foxglove_bridge", port=taken.getsockname()[1])
        result = subprocess.run([sys.executable, "-m", "services.foxglove_bridge", "--config", str(config)],
                                cwd=procs.ROOT, capture_output=True, text=True, timeout=60,
                                env=dict(os.environ, PYTHONPATH=str(procs.ROOT)))
    assert result.returncode == 2 and "cannot serve" in result.stderr
