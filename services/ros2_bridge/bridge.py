"""Which keys become ROS 2 topics, and the checks on what ROS 2 sends back (pure: no session)."""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

from runtime.recording import matches
from schemas import codec, keys

from . import rmw


class Refused(ValueError):
    """A ROS 2 sample the bridge does not pass on (counted as malformed, logged)."""


@dataclass
class Outlet:
    """One ROS 2 publisher: a key of ours republished as a topic."""
    key: keys.Key
    entity_id: int
    ros_key: str
    gid: bytes
    sequence: int = 0


@dataclass(frozen=True)
class Inlet:
    """One ROS 2 subscription: a topic taken back onto a key of ours."""
    key: keys.Key
    entity_id: int
    ros_key: str          # the key ROS 2 publishers put on
    listen: str           # what the bridge subscribes to: the topic under any type, so a wrong
                          # type or hash arrives and is refused where a real subscriber would not hear it


def _gid(session_id: str, entity_id: int) -> bytes:
    # unique per session and entity, as rmw_zenoh's are; ROS 2 tools only compare them
    return hashlib.sha256(f"{session_id}/{entity_id}".encode()).digest()[:rmw.GID_LENGTH]


@dataclass
class Bridge:
    node: rmw.Node
    outlets: dict[str, Outlet] = field(default_factory=dict)   # by our key expression
    inlets: dict[str, Inlet] = field(default_factory=dict)     # by key name
    depth: int = 10
    forwarded: int = 0      # our samples put as ROS 2 topics
    received: int = 0       # ROS 2 samples put on our keys
    refused: int = 0
    other: int = 0          # our samples on keys that are not bridged

    @classmethod
    def create(cls, node: rmw.Node, filters: list[str], inbound: list[keys.Key], depth: int = 10) -> "Bridge":
        """Outlets for the recorded topic keys that match the filters, inlets for the inbound keys."""
        bridge = cls(node=node, depth=depth)
        entity = 1
        for key in keys.recorded_keys():
            if "{" in key.expr or not matches(key.expr, filters):
                continue
            ros_key = rmw.data_key(node.domain_id, rmw.topic_name(key), key.msgtype)
            bridge.outlets[key.expr] = Outlet(key, entity, ros_key, _gid(node.session_id, entity))
            entity += 1
        for key in inbound:
            topic = rmw.topic_name(key)
            bridge.inlets[key.name] = Inlet(key, entity, rmw.data_key(node.domain_id, topic, key.msgtype),
                                        f"{node.domain_id}/{topic.strip('/')}/**")
            entity += 1
        return bridge

    def tokens(self) -> list[str]:
        """The liveliness tokens that make the bridge a node with its publishers and subscriptions."""
        qos = rmw.qos_keyexpr(self.depth)
        out = [self.node.token()]
        out += [self.node.endpoint_token(o.entity_id, "MP", rmw.topic_name(o.key), o.key.msgtype, qos)
                for o in self.outlets.values()]
        out += [self.node.endpoint_token(i.entity_id, "MS", rmw.topic_name(i.key), i.key.msgtype, qos)
                for i in self.inlets.values()]
        return out

    def outbound(self, expr: str, now_ns: int) -> tuple[Outlet, bytes] | None:
        """A sample of ours on `expr`: the outlet to put it on and its attachment (None: not bridged)."""
        outlet = self.outlets.get(expr)
        if outlet is None:
            self.other += 1
            return None
        outlet.sequence += 1
        self.forwarded += 1
        return outlet, rmw.Attachment(outlet.sequence, now_ns, outlet.gid).encode()

    def inbound(self, name: str, ros_key: str, payload: bytes, attachment: bytes | None) -> keys.Key:
        """A ROS 2 sample heard for inlet `name`: the key to put it on, or Refused with the reason."""
        inlet = self.inlets[name]
        try:
            rmw.Attachment.decode(attachment)
            wire = rmw.parse_data_key(ros_key)
        except rmw.WireError as exc:
            self.refused += 1
            raise Refused(str(exc)) from None
        expected = rmw.parse_data_key(inlet.ros_key)
        if (wire.type_name, wire.type_hash) != (expected.type_name, expected.type_hash):
            self.refused += 1
            raise Refused(f"{wire.topic} carries {expected.type_name} {expected.type_hash}, "
                          f"got {wire.type_name} {wire.type_hash}")
        try:
            codec.decode(payload, inlet.key.msgtype)
        except codec.DecodeError as exc:
            self.refused += 1
            raise Refused(str(exc)) from None
        self.received += 1
        return inlet.key
