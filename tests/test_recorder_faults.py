"""The recorder under faults: a flood beyond its queue, and a write that fails (a full disk)."""
from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import time

import zenoh
from mcap.reader import make_reader

from runtime.recording import read, recover
from schemas import keys
from tests import procs
from tests.recording_helpers import (command, config_with, depth_image, encoded, health_detail, wait_detail,
                                     wait_matched)


def summary_and_messages(path):
    """The file's summary and its messages through the mcap package's seeking reader (CRCs checked)."""
    with open(path, "rb") as fh:
        reader = make_reader(fh, validate_crcs=True)
        summary = reader.get_summary()
        messages = [(c.topic, m.data) for _, c, m in reader.iter_messages(log_time_order=False)]
    return summary, messages


def test_flood_beyond_the_queue_is_counted_as_dropped_and_the_file_stays_valid(tmp_path, zenoh_ns, wall_config):
    out = tmp_path / "rec"
    # a queue of 1 MiB (three 300 KB images) and a slow writer: zstd level 15, a chunk per image
    config = config_with(wall_config, tmp_path / "rec.toml", "recorder", directory=str(out), queue_mib=1.0,
                         compression_level=15, chunk_kib=64)
    z = procs.session()
    try:
        with procs.running("services.recorder", "--config", str(config), service="recorder", zsession=z) as proc:
            images = z.declare_publisher(keys.lookup("grasp_quality").expr,
                                         congestion_control=zenoh.CongestionControl.BLOCK)
            commands = z.declare_publisher(keys.lookup("cycle_command").expr,
                                           congestion_control=zenoh.CongestionControl.BLOCK)
            wait_matched(images)
            wait_matched(commands)
            flood = [encoded(depth_image(i, float(i))) for i in range(30)]
            for payload in flood:
                images.put(payload)
            deadline = time.monotonic() + 30
            while True:   # every image is either written or dropped, and the queue is empty again
                detail = health_detail(z, "recorder")
                if int(detail["written"]) + int(detail["dropped"]) >= len(flood) and detail["queued_bytes"] == "0":
                    break
                assert time.monotonic() < deadline, f"the flood was not worked off in 30 s: {detail}"
                time.sleep(0.1)
            dropped, written = int(detail["dropped"]), int(detail["written"])
            assert dropped > 0 and written > 0 and written + dropped == len(flood), detail
            assert detail["write_errors"] == "0", detail
            health = procs.query_health(z, "recorder")
            assert health.status == "ok" and proc.poll() is None
            # it still records: what comes after the flood is written
            after = [encoded(command("start", i, 100.0 + i)) for i in range(3)]
            for payload in after:
                commands.put(payload)
            detail = wait_detail(z, "recorder", "written", written + len(after))
            assert int(detail["dropped"]) == dropped, detail
    finally:
        z.close()
    (path,) = sorted(out.glob("*.mcap"))
    summary, messages = summary_and_messages(path)   # finished: summary, footer, valid chunks
    assert summary.statistics.message_count == written + len(after) == len(messages)
    images_kept = [data for topic, data in messages if topic == "/loader/grasp/quality"]
    assert len(images_kept) == written and all(data in flood for data in images_kept)
    assert [data for topic, data in messages if topic == "/loader/cycle/command"] == after


def _file_size_limit(limit: int):
    def preexec() -> None:   # the disk "fills up" at `limit` bytes per file
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return preexec


def test_a_failed_write_is_logged_counted_and_ends_the_recorder_with_exit_1(tmp_path, zenoh_ns, wall_config):
    out = tmp_path / "rec"
    config = config_with(wall_config, tmp_path / "rec.toml", "recorder", directory=str(out), chunk_kib=64)
    limit = 1 << 20   # about three 300 KB images
    log = tempfile.TemporaryFile(mode="w+")
    z = procs.session()
    # the recorder itself ignores SIGXFSZ: the write past the limit must fail with EFBIG, not kill it
    proc = subprocess.Popen([sys.executable, "-m", "services.recorder", "--config", str(config)],
                            cwd=procs.ROOT, env=dict(os.environ, PYTHONPATH=str(procs.ROOT), PYTHONUNBUFFERED="1"),
                            stdout=log, stderr=subprocess.STDOUT, text=True, preexec_fn=_file_size_limit(limit))
    try:
        procs.wait_alive(z, "recorder", 30, proc)
        images = z.declare_publisher(keys.lookup("grasp_quality").expr,
                                     congestion_control=zenoh.CongestionControl.BLOCK)
        wait_matched(images)
        sent = []
        for i in range(12):   # one at a time, until one fails (the fourth or so)
            sent.append(encoded(depth_image(i, float(i))))
            images.put(sent[-1])
            deadline = time.monotonic() + 15
            while True:
                detail = health_detail_or_none(z)   # None: no answer, it is on its way out
                if detail is None or int(detail["written"]) + int(detail["write_errors"]) >= len(sent):
                    break
                assert time.monotonic() < deadline, detail
                time.sleep(0.05)
            if detail is None or int(detail["write_errors"]):
                break
        assert len(sent) < 12, "12 images of 300 KB went into a file limited to 1 MiB"
        # it stops by itself, soon, with exit code 1 (no SIGTERM from here)
        rc = proc.wait(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        z.close()
    log.seek(0)
    output = log.read()
    log.close()
    assert rc == 1, (rc, output[-3000:])
    (path,) = sorted(out.glob("*.mcap"))
    assert path.stat().st_size == limit   # it wrote up to the limit, then the write failed
    assert f"recorder: stopped: writing {path} failed: [Errno 27] File too large" in output, output[-3000:]
    records = [json.loads(line) for line in output.splitlines() if line.startswith("{")]
    (error,) = [r for r in records if r.get("msg") == "recording write failed: recording stopped"]
    assert error["errno"] == 27 and error["file"] == str(path), error
    (finished,) = [r for r in records if r.get("msg") == "recording finished"]
    assert finished["write_errors"] >= 1 and finished["written"] >= 2, finished
    assert finished["written"] + finished["write_errors"] + finished["dropped"] == len(sent), (finished, len(sent))
    # what reached the disk before the limit is recovered, intact, in order
    result = recover(path, tmp_path / "fixed.mcap")
    assert not result.chunks_ok and result.messages == finished["written"], (result, finished)
    assert [m.data for m in read(tmp_path / "fixed.mcap")] == sent[:result.messages]


def health_detail_or_none(z):
    health = procs.query_health(z, "recorder", timeout=1.0)
    return None if health is None else dict(item.split("=", 1) for item in health.detail.split())
