"""The coordinator's state file under faults (issue 14, defect 2).

A corrupt, truncated or empty state file (what a power cut during a write leaves) must not kill or
hang the coordinator: it is refused with a logged fault and the coordinator goes live on a fresh
inventory. Writes are atomic and durable, so a writer killed at any moment leaves the old or the
new inventory. And any service whose main fails after its `Service` is built exits non-zero at
once, so that the launcher and compose restart it (before, zenoh's callback threads kept it alive).
"""
from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from schemas import codec
from services.coordinator.machine import Inventory
from services.coordinator.state_file import load_inventory, parse_inventory, save_inventory, StateFileError
from tests import procs

T = codec.msgtype

GOOD = {"cycles": 7, "grasps_attempted": 9, "grasps_succeeded": 8, "logs_loaded": 12,
        "cycle_times": [30.5, 31.25]}
GOOD_BYTES = json.dumps(GOOD).encode()

BAD_FILES = {
    "corrupt": b"\x00\x17\xff garbage {{",
    "truncated": GOOD_BYTES[: len(GOOD_BYTES) // 2],
    "empty": b"",
}


# --- the file itself ---------------------------------------------------------------------------

def test_a_saved_inventory_loads_back_and_no_file_is_no_problem(tmp_path):
    path = tmp_path / "sub" / "inventory.json"
    assert load_inventory(str(path)) == (None, None)       # first start: nothing kept yet
    assert load_inventory("") == (None, None)               # not kept at all
    save_inventory(str(path), Inventory(**GOOD))
    assert load_inventory(str(path)) == (Inventory(**GOOD), None)
    assert [p.name for p in path.parent.iterdir()] == ["inventory.json"]  # no temporary left


@pytest.mark.parametrize("content, fragment", [
    (BAD_FILES["corrupt"], "not text"),
    (b"garbage", "not valid JSON"),
    (BAD_FILES["truncated"], "not valid JSON, truncated or corrupt"),
    (BAD_FILES["empty"], "empty"),
    (b"  \n", "empty"),
    (b"[1, 2]", "expected a JSON object"),
    (json.dumps({**GOOD, "pallets": 3}).encode(), "unknown field(s) 'pallets'"),
    (json.dumps({**GOOD, "cycles": "7"}).encode(), "cycles: expected an integer"),
    (json.dumps({**GOOD, "cycles": True}).encode(), "cycles: expected an integer"),
    (json.dumps({**GOOD, "logs_loaded": -1}).encode(), "cannot be negative"),
    (json.dumps({**GOOD, "cycle_times": 3.0}).encode(), "cycle_times: expected a list"),
    (json.dumps({**GOOD, "cycle_times": [1.0, "x"]}).encode(), "cycle_times[1]: expected a number"),
    (json.dumps({**GOOD, "failed_grasps": [[0, 4.2]]}).encode(), "failed_grasps[0]: expected 3 values, got 2"),
    (json.dumps({**GOOD, "failed_grasps": [[0, "x", 1.0]]}).encode(), "failed_grasps[0][1]: expected a number"),
])
def test_a_bad_file_is_refused_with_the_reason_and_kept_aside(tmp_path, content, fragment):
    path = tmp_path / "inventory.json"
    path.write_bytes(content)
    inventory, problem = load_inventory(str(path))
    assert inventory is None and problem is not None
    assert fragment in problem and str(path) in problem, problem
    assert not path.exists() and (tmp_path / "inventory.json.corrupt").read_bytes() == content
    with pytest.raises(StateFileError, match="."):
        parse_inventory(content)


def test_an_unreadable_file_is_refused(tmp_path):
    path = tmp_path / "inventory.json"
    path.mkdir()                                            # a directory where the file should be
    inventory, problem = load_inventory(str(path))
    assert inventory is None and "cannot be read" in problem


def test_fields_missing_from_an_older_file_take_their_defaults():
    got = parse_inventory(json.dumps({"cycles": 3, "logs_loaded": 4}).encode())
    assert got == Inventory(cycles=3, logs_loaded=4)
    assert parse_inventory(json.dumps({**GOOD, "cycle_times": [1, 2.5]}).encode()).cycle_times == [1.0, 2.5]


def test_save_fsyncs_the_file_before_the_rename_and_the_directory_after(tmp_path, monkeypatch):
    calls = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        calls.append(("fsync", "dir" if os.path.isdir(f"/proc/self/fd/{fd}") else "file"))
        real_fsync(fd)

    def replace(src, dst):
        calls.append(("replace", os.path.basename(dst)))
        real_replace(src, dst)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    save_inventory(str(tmp_path / "inventory.json"), Inventory(**GOOD))
    assert calls == [("fsync", "file"), ("replace", "inventory.json"), ("fsync", "dir")]


WRITER = textwrap.dedent("""
    import sys
    from services.coordinator.machine import Inventory
    from services.coordinator.state_file import load_inventory, save_inventory
    path = sys.argv[1]
    inventory, problem = load_inventory(path)
    assert problem is None, problem
    inventory = inventory or Inventory()
    print("writing", flush=True)
    while True:
        inventory.cycles += 1
        inventory.logs_loaded += 2
        inventory.cycle_times = [float(inventory.cycles)] * 3000   # some 20 KB a write
        save_inventory(path, inventory)
""")


def test_a_writer_killed_at_any_moment_leaves_the_old_or_the_new_inventory(tmp_path):
    path = tmp_path / "inventory.json"
    save_inventory(str(path), Inventory(**GOOD))
    env = dict(os.environ, PYTHONPATH=str(procs.ROOT))
    rng = random.Random(14)
    seen = GOOD["cycles"]
    for kill in range(12):
        proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], cwd=procs.ROOT, env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            assert proc.stdout.readline().strip() == "writing", proc.stderr.read()
            time.sleep(rng.uniform(0.0, 0.3))
        finally:
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            proc.stdout.close()
            proc.stderr.close()
        inventory, problem = load_inventory(str(path))
        assert problem is None, f"kill {kill}: {problem}"
        # every inventory on disk is one whole write: the old one or a newer one, never a mix
        assert inventory.cycles >= seen and inventory.logs_loaded == GOOD["logs_loaded"] + 2 * (inventory.cycles - GOOD["cycles"])
        assert inventory.cycle_times == [float(inventory.cycles)] * 3000 or inventory.cycles == GOOD["cycles"]
        seen = inventory.cycles
    assert seen > GOOD["cycles"], "the writer never completed a write"


# --- the coordinator process -------------------------------------------------------------------

def coordinator_config(wall_config, state):
    procs.set_in_config(wall_config, "coordinator", "autostart = false", f'state_file = "{state}"')


def first_cycle_after_start(zs, timeout: float = 20.0) -> int:
    """Send "start" and return the cycle number of the coordinator's first event: the count goes
    on from the inventory it started with."""
    _, events = procs.typed_sub(zs, "cycle_events")
    control = procs.typed_pub(zs, "cycle_control").wait_matched()
    time.sleep(0.5)  # and our events subscriber routed from the coordinator (it has no matching status here)
    control(T("loader_msgs/msg/CycleCommand")(header=codec.header(time.time()), command="start", cycle=0))
    return events.get(timeout=timeout).cycle


def test_a_good_state_file_carries_the_count_on(zenoh_ns, wall_config, tmp_path):
    """The positive control for the test below: the inventory on file is the one used."""
    state = tmp_path / "inventory.json"
    state.write_bytes(GOOD_BYTES)
    coordinator_config(wall_config, state)
    zs = procs.session()
    try:
        with procs.running("services.coordinator", zsession=zs) as proc:
            assert first_cycle_after_start(zs) >= GOOD["cycles"]
        assert "state file refused" not in proc.output
    finally:
        zs.close()


@pytest.mark.parametrize("kind", sorted(BAD_FILES))
def test_a_bad_state_file_gives_a_live_coordinator_on_a_fresh_inventory(zenoh_ns, wall_config, tmp_path, kind):
    state = tmp_path / "inventory.json"
    state.write_bytes(BAD_FILES[kind])
    coordinator_config(wall_config, state)
    zs = procs.session()
    try:
        # live within the timeout (before: a traceback, then a process alive but never live)
        with procs.running("services.coordinator", zsession=zs, timeout=45.0) as proc:
            assert first_cycle_after_start(zs) <= 1          # counting from zero, not from 7
            assert procs.query_health(zs, "coordinator").status == "ok"
        refused = [json.loads(line) for line in proc.output.splitlines()
                   if line.startswith("{") and "state file refused" in line]
        assert len(refused) == 1 and refused[0]["level"] == "error", proc.output[-3000:]
        assert str(state) in refused[0]["reason"]
        assert "Traceback" not in proc.output
        assert (tmp_path / "inventory.json.corrupt").read_bytes() == BAD_FILES[kind]
    finally:
        zs.close()


# --- any service whose main fails --------------------------------------------------------------

def _reap(proc) -> None:
    """Kill a test's child if it is still running, and close its pipes."""
    if proc.poll() is None:
        proc.kill()
        proc.wait()
    proc.stdout.close()
    proc.stderr.close()


FAILING_MAIN = textwrap.dedent("""
    import sys, time
    from runtime import Service
    svc = Service("doomed", argv=sys.argv[2:])
    svc.subscribe("cycle_command", lambda msg: None)       # zenoh callback threads, as every service has
    svc.session.liveliness().declare_subscriber("loader/alive/*", lambda s: None, history=True)
    svc.every(0.1, lambda: None)
    print("raising", time.monotonic(), flush=True)
    if sys.argv[1] == "exception":
        raise RuntimeError("start failed")
    raise SystemExit("refusing to start: bad network map")
""")


@pytest.mark.parametrize("how", ["exception", "system_exit"])
def test_a_main_that_fails_after_building_its_service_exits_non_zero_at_once(zenoh_ns, wall_config, how):
    proc = subprocess.Popen([sys.executable, "-c", FAILING_MAIN, how, "--config", str(wall_config)],
                            cwd=procs.ROOT, env=dict(os.environ, PYTHONPATH=str(procs.ROOT)),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        marker = proc.stdout.readline().split()
        assert marker[:1] == ["raising"], proc.stderr.read()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            pytest.fail(f"still running 30 s after its main raised ({how})")
        took = time.monotonic() - float(marker[1])
        stderr = proc.stderr.read()
    finally:
        _reap(proc)
    assert proc.returncode == 1, stderr
    assert took < 8.0, f"took {took:.1f} s to exit after main raised"
    if how == "exception":
        assert "RuntimeError: start failed" in stderr and '"failed, exiting"' in stderr
    else:
        assert "bad network map" in stderr


STALLING_CLOSE = textwrap.dedent("""
    import sys, threading, time
    from runtime import Service
    svc = Service("stuck", argv=sys.argv[1:])
    svc.subscribe("cycle_command", lambda msg: None)


    class Stuck:       # the Zenoh session, but its close never returns (as once in the test runs)
        def __init__(self, session):
            self.session = session

        def __getattr__(self, name):
            return getattr(self.session, name)

        def close(self):
            threading.Event().wait()

    svc.session = Stuck(svc.session)
    print("serving", flush=True)
    svc.run()
""")


def test_a_signalled_service_whose_close_stalls_still_exits(zenoh_ns, wall_config):
    from runtime.service import CLOSE_GRACE_S
    proc = subprocess.Popen([sys.executable, "-c", STALLING_CLOSE, "--config", str(wall_config)],
                            cwd=procs.ROOT, env=dict(os.environ, PYTHONPATH=str(procs.ROOT)),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "serving", proc.stderr.read()
        time.sleep(0.5)
        sent = time.monotonic()
        proc.terminate()
        try:
            proc.wait(timeout=CLOSE_GRACE_S + 10)
        except subprocess.TimeoutExpired:
            pytest.fail(f"still running {CLOSE_GRACE_S + 10:.0f} s after SIGTERM")
        took = time.monotonic() - sent
        stderr = proc.stderr.read()
    finally:
        _reap(proc)
    assert proc.returncode == 0, stderr
    assert CLOSE_GRACE_S - 1 < took < CLOSE_GRACE_S + 5     # it waited for the close, then ended
    assert "shutdown stalled" in stderr
