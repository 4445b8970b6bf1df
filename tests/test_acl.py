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


def drain(inbox, wait=1.0):
    time.sleep(wait)
    items = []
    while not inbox.empty():
        items.append(inbox.get())
    return items


def test_only_trajectory_puts_setpoints_only_coordinator_starts_cycles(router):
    bridge = client(router, "can_bridge")
    trajectory = client(router, "trajectory")
    coordinator = client(router, "coordinator")
    rogue = client(router, "perception")
    try:
        _sub1, setpoints = collect(bridge, "loader/crane/**")
        _sub2, cycles = collect(bridge, "loader/cycle/**")
        _sub3, logs = collect(bridge, "loader/perception/**")
        time.sleep(0.5)
        trajectory.put("loader/crane/setpoints", b"from trajectory")
        rogue.put("loader/crane/setpoints", b"from rogue")
        rogue.put("loader/crane/grapple_command", b"rogue grapple")
        coordinator.put("loader/crane/setpoints", b"from coordinator")
        coordinator.put("loader/cycle/command", b"start by coordinator")
        trajectory.put("loader/cycle/command", b"start by trajectory")
        rogue.put("loader/cycle/command", b"start by rogue")
        rogue.put("loader/perception/logs", b"logs are fine")
        assert drain(setpoints) == [("loader/crane/setpoints", b"from trajectory")]
        assert drain(cycles, 0.1) == [("loader/cycle/command", b"start by coordinator")]
        assert drain(logs, 0.1) == [("loader/perception/logs", b"logs are fine")]
    finally:
        for s in (bridge, trajectory, coordinator, rogue):
            s.close()


def test_unknown_or_wrong_password_is_not_served(router):
    bridge = client(router, "can_bridge")
    try:
        _sub, inbox = collect(bridge, "loader/**")
        for user, password in (("trajectory", "wrong"), ("intruder", "x")):
            try:
                intruder = client(router, user, password)
            except zenoh.ZError:
                continue  # refused at connection: good
            intruder.put("loader/crane/setpoints", b"intruder")
            time.sleep(0.3)
            intruder.close()
        # positive control in the same window: the real trajectory service's setpoints do arrive
        trajectory = client(router, "trajectory")
        try:
            time.sleep(0.3)
            trajectory.put("loader/crane/setpoints", b"from trajectory")
            assert drain(inbox, 0.5) == [("loader/crane/setpoints", b"from trajectory")]
        finally:
            trajectory.close()
    finally:
        bridge.close()


def test_router_refuses_a_missing_configuration_with_its_path(tmp_path):
    missing = tmp_path / "nope.json5"
    result = subprocess.run([sys.executable, "-m", "runtime.router", str(missing)], cwd=ROOT,
                            capture_output=True, text=True, timeout=60)
    assert result.returncode != 0 and f"{missing} not found" in result.stderr
