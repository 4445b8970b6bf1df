"""The secured router: only the trajectory service puts setpoints, only the coordinator cycle commands."""
import queue
import socket
import subprocess
import sys
import time

import pytest
import zenoh

from runtime.config import ZenohSettings
from runtime.session import open_session
from tests.procs import ROOT

USERS = {"trajectory": "pw-t", "coordinator": "pw-c", "can_bridge": "pw-b", "perception": "pw-p"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def router(tmp_path):
    creds = tmp_path / "credentials.txt"
    creds.write_text("".join(f"{u}:{p}\n" for u, p in USERS.items()))
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "runtime.router", str(ROOT / "config/router/router.json5"),
         "--listen", endpoint, "--credentials", str(creds)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                break
        time.sleep(0.1)
    else:
        proc.kill()
        pytest.fail(f"router did not listen: {proc.stdout.read()}")
    yield endpoint
    proc.terminate()
    assert proc.wait(timeout=10) == 0


def client(endpoint, user, password=None):
    return open_session(ZenohSettings(mode="client", connect=[endpoint], listen=[],
                                      multicast_scouting=False, user=user,
                                      password=USERS.get(user, "") if password is None else password))


def collect(session, expr):
    inbox = queue.Queue()
    sub = session.declare_subscriber(expr, lambda s: inbox.put((str(s.key_expr), s.payload.to_bytes())))
    return sub, inbox


def wait_until(predicate, what, timeout=10.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def routed(sender, inbox, key):
    """Put probes on key until one arrives: the route through the router exists from then on."""
    seen = []

    def arrived():
        sender.put(key, b"probe")
        while not inbox.empty():
            seen.append(inbox.get())
        return any(data == b"probe" for _, data in seen)

    wait_until(arrived, f"a route for {key}")


def collect_until(inbox, marker, seen):
    """Take messages into seen until marker (the sender's last, allowed put) has come."""
    def arrived():
        while not inbox.empty():
            seen.append(inbox.get())
        return any(data == marker for _, data in seen)

    wait_until(arrived, f"the marker {marker!r}")
    return [item for item in seen if item[1] != b"probe"]


def test_only_trajectory_puts_setpoints_only_coordinator_starts_cycles(router):
    bridge = client(router, "can_bridge")
    trajectory = client(router, "trajectory")
    coordinator = client(router, "coordinator")
    rogue = client(router, "perception")
    try:
        _sub1, setpoints = collect(bridge, "loader/crane/**")
        _sub2, cycles = collect(bridge, "loader/cycle/**")
        _sub3, logs = collect(bridge, "loader/perception/**")
        routed(trajectory, setpoints, "loader/crane/setpoints")
        routed(coordinator, cycles, "loader/cycle/command")
        routed(rogue, logs, "loader/perception/logs")
        # each sender's refused puts come before an allowed one of its own: the router handles a
        # session's puts in order, so once that one has arrived, a refused put that got through
        # would have arrived before it
        rogue.put("loader/crane/setpoints", b"from rogue")
        rogue.put("loader/crane/grapple_command", b"rogue grapple")
        rogue.put("loader/cycle/command", b"start by rogue")
        rogue.put("loader/perception/logs", b"logs are fine")
        coordinator.put("loader/crane/setpoints", b"from coordinator")
        coordinator.put("loader/cycle/command", b"start by coordinator")
        trajectory.put("loader/cycle/command", b"start by trajectory")
        trajectory.put("loader/crane/setpoints", b"from trajectory")
        seen_logs, seen_cycles, seen_setpoints = [], [], []
        assert collect_until(logs, b"logs are fine", seen_logs) == [("loader/perception/logs", b"logs are fine")]
        assert collect_until(cycles, b"start by coordinator", seen_cycles) == \
            [("loader/cycle/command", b"start by coordinator")]
        assert collect_until(setpoints, b"from trajectory", seen_setpoints) == \
            [("loader/crane/setpoints", b"from trajectory")]
        # the trajectory's refused cycle command was put before its setpoints: now that those came, it would have too
        assert collect_until(cycles, b"start by coordinator", seen_cycles) == \
            [("loader/cycle/command", b"start by coordinator")]
    finally:
        for s in (bridge, trajectory, coordinator, rogue):
            s.close()


def test_unknown_or_wrong_password_is_not_served(router):
    bridge = client(router, "can_bridge")
    try:
        _sub, inbox = collect(bridge, "loader/**")
        trajectory = client(router, "trajectory")
        try:
            routed(trajectory, inbox, "loader/crane/setpoints")
            for user, password in (("trajectory", "wrong"), ("intruder", "x")):
                try:
                    intruder = client(router, user, password)
                except zenoh.ZError:
                    continue  # refused at connection: good
                intruder.put("loader/crane/setpoints", b"intruder")
                intruder.put("loader/perception/logs", b"intruder logs")
                intruder.close()
            # positive control after them: the real trajectory service's setpoints do arrive
            trajectory.put("loader/crane/setpoints", b"from trajectory")
            seen = collect_until(inbox, b"from trajectory", [])
            assert seen == [("loader/crane/setpoints", b"from trajectory")]
        finally:
            trajectory.close()
    finally:
        bridge.close()


def test_router_refuses_a_missing_configuration_with_its_path(tmp_path):
    missing = tmp_path / "nope.json5"
    result = subprocess.run([sys.executable, "-m", "runtime.router", str(missing)], cwd=ROOT,
                            capture_output=True, text=True, timeout=60)
    assert result.returncode != 0 and f"{missing} not found" in result.stderr
