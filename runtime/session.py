"""Opening a Zenoh session from the deployment's [zenoh] settings."""
from __future__ import annotations

import json

import zenoh

from schemas import keys

from .config import ZenohSettings


def zenoh_config(settings: ZenohSettings) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(settings.mode))
    if settings.connect:
        conf.insert_json5("connect/endpoints", json.dumps(settings.connect))
    if settings.listen and settings.mode != "client":
        conf.insert_json5("listen/endpoints", json.dumps(settings.listen))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(settings.multicast_scouting))
    if settings.multicast_scouting:
        conf.insert_json5("scouting/multicast/interface", json.dumps(settings.scouting_interface))
    if settings.namespace:
        conf.insert_json5("namespace", json.dumps(settings.namespace))
    if settings.user:
        conf.insert_json5(
            "transport/auth/usrpwd",
            json.dumps({"user": settings.user, "password": settings.password}),
        )
    conf.insert_json5("transport/shared_memory/enabled", json.dumps(settings.shared_memory))
    return conf


def open_session(settings: ZenohSettings) -> zenoh.Session:
    return zenoh.open(zenoh_config(settings))


def congestion_control(key: keys.Key) -> zenoh.CongestionControl:
    """Events (rate 0: commands, grasps, cycle events) must not be lost under load; periodic
    streams (frames, joint states) would rather drop a stale sample than block the producer."""
    return zenoh.CongestionControl.BLOCK if key.rate_hz == 0 else zenoh.CongestionControl.DROP


def declare_key_publisher(session: zenoh.Session, key: keys.Key, expr: str | None = None) -> zenoh.Publisher:
    """A publisher for a key-table key, with the table's congestion rule."""
    return session.declare_publisher(expr or key.expr, congestion_control=congestion_control(key))
