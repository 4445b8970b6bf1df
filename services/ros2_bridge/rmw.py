"""rmw_zenoh's wire format (ros2/rmw_zenoh docs/design.md, Jazzy and newer), as pure functions.

- data key:         <domain_id>/<fully qualified topic, no leading '/'>/<DDS type name>/<type hash>
- attachment:       int64 LE sequence number, int64 LE source timestamp (ns), 1 byte GID length (16),
                    the 16-byte GID: 33 bytes on every sample (rmw_zenoh drops a sample without)
- liveliness token: @ros2_lv/<domain>/<session id>/<node id>/<entity id>/<kind>/<enclave>/<namespace>/
                    <node>[/<topic>/<type name>/<type hash>/<qos>], names mangled ('/' -> '%'),
                    an empty enclave or namespace written '%'
- qos:              <reliability>:<durability>:<history>,<depth>:<deadline s>,<ns>:<lifespan s>,<ns>:
                    <liveliness>,<s>,<ns>, rmw enum values, a field left empty where it is the default
"""
from __future__ import annotations

import struct
from dataclasses import dataclass

from schemas import codec, keys

PREFIX = "@ros2_lv"
GID_LENGTH = 16
_ATTACHMENT = struct.Struct("<qqB")
ATTACHMENT_SIZE = _ATTACHMENT.size + GID_LENGTH   # 33
ENTITY_KINDS = ("NN", "MP", "MS", "SS", "SC")
# rmw/types.h: what the bridge's endpoints announce
RELIABLE, VOLATILE, KEEP_LAST = 1, 2, 1


class WireError(ValueError):
    """A sample that does not follow rmw_zenoh's format."""


def topic_name(key: keys.Key) -> str:
    """A key's ROS 2 topic: its expression under '/' (loader/crane/faults -> /loader/crane/faults)."""
    return "/" + key.expr


def dds_type_name(msgtype: str) -> str:
    """'pkg/msg/Name' as DDS registers it: 'pkg::msg::dds_::Name_'."""
    package, kind, name = msgtype.split("/")
    return f"{package}::{kind}::dds_::{name}_"


def data_key(domain_id: int, topic: str, msgtype: str) -> str:
    """The Zenoh key of a topic's samples, e.g. 0/chatter/std_msgs::msg::dds_::String_/RIHS01_df66..."""
    return f"{domain_id}/{topic.strip('/')}/{dds_type_name(msgtype)}/{codec.type_hash(msgtype)}"


def mangle(name: str) -> str:
    """A name inside a liveliness token: '/' becomes '%', and an empty name is '%'."""
    return name.replace("/", "%") if name else "%"


def qos_keyexpr(depth: int = 10, reliability: int = RELIABLE, durability: int = VOLATILE,
                history: int = KEEP_LAST) -> str:
    """The QoS part of an endpoint's token; deadline, lifespan and liveliness are the defaults.
    Reliability, durability and history are written out (a reader takes them either way)."""
    return f"{reliability}:{durability}:{history},{depth}:,:,:,,"


@dataclass(frozen=True)
class Node:
    domain_id: int
    session_id: str      # the Zenoh session id, hex
    node_id: int
    name: str
    namespace: str = ""
    enclave: str = ""

    def token(self) -> str:
        return (f"{PREFIX}/{self.domain_id}/{self.session_id}/{self.node_id}/{self.node_id}/NN/"
                f"{mangle(self.enclave)}/{mangle(self.namespace)}/{self.name}")

    def endpoint_token(self, entity_id: int, kind: str, topic: str, msgtype: str, qos: str) -> str:
        if kind not in ENTITY_KINDS[1:]:
            raise ValueError(f"entity kind must be one of {ENTITY_KINDS[1:]}, got {kind!r}")
        return (f"{PREFIX}/{self.domain_id}/{self.session_id}/{self.node_id}/{entity_id}/{kind}/"
                f"{mangle(self.enclave)}/{mangle(self.namespace)}/{self.name}/{mangle(topic)}/"
                f"{dds_type_name(msgtype)}/{codec.type_hash(msgtype)}/{qos}")


@dataclass(frozen=True)
class Attachment:
    sequence: int
    timestamp_ns: int
    gid: bytes

    def encode(self) -> bytes:
        if len(self.gid) != GID_LENGTH:
            raise ValueError(f"a GID has {GID_LENGTH} bytes, got {len(self.gid)}")
        return _ATTACHMENT.pack(self.sequence, self.timestamp_ns, GID_LENGTH) + self.gid

    @classmethod
    def decode(cls, data: bytes | None) -> "Attachment":
        if data is None:
            raise WireError("no attachment (rmw_zenoh puts a sequence number, timestamp and GID on every sample)")
        if len(data) != ATTACHMENT_SIZE:
            raise WireError(f"attachment of {len(data)} bytes, not {ATTACHMENT_SIZE}")
        sequence, timestamp_ns, gid_length = _ATTACHMENT.unpack_from(data)
        if gid_length != GID_LENGTH:
            raise WireError(f"attachment GID length {gid_length}, not {GID_LENGTH}")
        return cls(sequence, timestamp_ns, bytes(data[_ATTACHMENT.size:]))


@dataclass(frozen=True)
class DataKey:
    domain_id: int
    topic: str           # fully qualified, with its leading '/'
    type_name: str       # DDS type name
    type_hash: str


def parse_data_key(expr: str) -> DataKey:
    """Split a data key into its parts (the topic may hold '/'); a malformed one raises WireError."""
    parts = expr.split("/")
    if len(parts) < 4 or not parts[0].isdigit() or not all(parts[1:-2]):
        raise WireError(f"not an rmw_zenoh data key: {expr!r}")
    return DataKey(int(parts[0]), "/" + "/".join(parts[1:-2]), parts[-2], parts[-1])
