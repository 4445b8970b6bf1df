"""`runtime.launcher --secure` on one host: the secured router (usrpwd + the ACL generated from the
key table) with every service its client. Setpoints from a foreign peer, from a client without a
password, or from a service the key table does not make their publisher never reach the CAN
bridge; the trajectory service's user's do."""
from __future__ import annotations

import time

import numpy as np
import pytest

from runtime import config as cfg
from runtime.health import health
from runtime.launcher import Stack
from runtime.session import declare_key_publisher, open_session
from schemas import codec, keys
from tests.test_can_bridge import can_bus  # noqa: F401 (fixture: a CAN bus of this test's own)

SETPOINT = codec.msgtype("sensor_msgs/msg/JointState")(
    header=codec.header(0.0), name=["slew"], position=np.array([0.1]), velocity=np.zeros(1), effort=np.zeros(0))


def put_setpoints(session, n: int = 20) -> None:
    pub = declare_key_publisher(session, keys.lookup("joint_setpoints"))
    for _ in range(n):
        pub.put(codec.encode(SETPOINT).obj)
        time.sleep(0.02)
    pub.undeclare()


def test_only_the_trajectory_user_puts_setpoints_that_reach_the_bridge(tmp_path, wall_config, can_bus):
    with Stack(profiles=["sim"], only=["can_bridge"], config=str(wall_config), secure=True,
               log_dir=tmp_path / "logs", echo=lambda *_: None) as stack:
        router = stack.router

        def session_as(user: str, **env):
            return open_session(cfg.zenoh_settings({}, "test", {**router.client_env(user), **env}))

        def setpoints_in() -> int:
            return health(stack.session, "can_bridge").messages_in

        assert setpoints_in() == 0
        foreign = open_session(cfg.ZenohSettings())   # a peer on this host's loopback, no user
        put_setpoints(foreign)
        foreign.close()
        (tmp_path / "guess").write_text("not-the-password")
        try:   # a client that knows the router and a user, not the password: the router refuses it
            stranger = session_as("trajectory", LOADER_ZENOH_PASSWORD_FILE=str(tmp_path / "guess"))
        except Exception:   # zenoh.open: no endpoint would take it
            stranger = None
        if stranger is not None:
            put_setpoints(stranger)
            stranger.close()
        perception = session_as("perception")   # a real user, not a publisher of setpoints
        put_setpoints(perception)
        perception.close()
        time.sleep(1.0)
        assert setpoints_in() == 0
        trajectory = session_as("trajectory")
        put_setpoints(trajectory)
        deadline = time.monotonic() + 10.0
        while setpoints_in() == 0 and time.monotonic() < deadline:
            time.sleep(0.2)
        trajectory.close()
        assert setpoints_in() > 0
