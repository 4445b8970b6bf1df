"""ROS 2 bridge: our keys as rmw_zenoh topics, and cycle control and the e-stop back from ROS 2.

A ROS 2 Jazzy node with RMW_IMPLEMENTATION=rmw_zenoh_cpp that reaches our router sees a node
/loader_bridge publishing /loader/... with our message types (loader_msgs from schemas/msg), and
may publish /loader/cycle/control and /loader/crane/estop. See README "Using the stack from ROS 2".
"""
from __future__ import annotations

import sys

import zenoh

from runtime import Service
from schemas import processes

from . import rmw
from .bridge import Bridge, Refused
from .settings import Settings


def refuse(svc: Service, expr: str, reason: str, size: int) -> None:
    svc.counters.malformed += 1
    svc.warn_malformed("refused ROS 2 sample", expr, reason, bytes=size)


def main(argv=None):
    svc = Service("ros2_bridge", Settings, argv)
    settings = svc.settings
    takes = {k.name for k in processes.publishes("ros2_bridge")}
    if not set(settings.inbound) <= takes:
        sys.stderr.write(f"ros2_bridge: refusing to start: {svc.config_file}: [ros2_bridge] inbound "
                         f"{sorted(set(settings.inbound) - takes)} are not keys it may put "
                         f"(it may put {sorted(takes)})\n")
        svc.close()
        raise SystemExit(2)
    node = rmw.Node(settings.domain_id, str(svc.session.info.zid()), 0, settings.node, settings.namespace)
    ours = {"cycle_control": svc.publisher("cycle_control"), "estop": svc.publisher("estop")}
    bridge = Bridge.create(node, settings.keys, [ours[name].key for name in settings.inbound],
                                        settings.depth)
    svc.detail = lambda: (f"topics={len(bridge.outlets)} inbound={len(bridge.inlets)} forwarded={bridge.forwarded} "
                          f"received={bridge.received} refused={bridge.refused} other={bridge.other}")
    ros_publishers = {expr: svc.session.declare_publisher(o.ros_key) for expr, o in bridge.outlets.items()}
    tokens = [svc.session.liveliness().declare_token(t) for t in bridge.tokens()]

    def on_ours(sample):
        expr = str(sample.key_expr)
        svc.counters.messages_in += 1
        found = bridge.outbound(expr, int(svc.clock.now() * 1e9))
        if found is not None:
            _, attachment = found
            ros_publishers[expr].put(sample.payload, attachment=attachment)
            svc.counters.messages_out += 1

    def on_ros(name):
        def handle(sample):
            svc.counters.messages_in += 1
            attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
            payload = sample.payload.to_bytes()
            try:
                key = bridge.inbound(name, str(sample.key_expr), payload, attachment)
            except Refused as exc:
                refuse(svc, str(sample.key_expr), str(exc), len(payload))
                return
            ours[key.name].put_raw(payload)
        return handle

    # REMOTE: neither side hears what the bridge itself puts, so nothing comes back round
    svc.session.declare_subscriber("loader/**", on_ours, allowed_origin=zenoh.Locality.REMOTE)
    for name, inlet in bridge.inlets.items():
        svc.session.declare_subscriber(inlet.listen, on_ros(name), allowed_origin=zenoh.Locality.REMOTE)
    svc.log.info("bridging", extra={"node": node.name, "domain_id": node.domain_id,
                                    "topics": len(bridge.outlets), "inbound": sorted(bridge.inlets)})
    try:
        svc.run()
    finally:
        for token in tokens:
            token.undeclare()
