"""CDR encoding of every message through one rosbags typestore (ROS 2 Jazzy + loader_msgs).

Jazzy, not Humble: its types carry RIHS01 hashes (REP 2011), which rmw_zenoh puts in every key, and
Humble traffic does not mix with it. The CDR of every type we use is the same in both."""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from rosbags.typesys import Stores, get_typestore, get_types_from_msg

MSG_DIR = Path(__file__).parent / "msg"
PACKAGE = "loader_msgs"


class DecodeError(ValueError):
    """A payload that does not decode as the key's message type."""


@lru_cache(maxsize=1)
def typestore():
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for path in sorted(MSG_DIR.glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"{PACKAGE}/msg/{path.stem}"))
    store.register(types)
    return store


def msgtype(name: str):
    """The message class for 'pkg/msg/Name', to build messages with."""
    return typestore().types[name]


def encode(msg: Any) -> memoryview:
    """CDR bytes of a message (a view: hand it to zenoh as bytes only once, see runtime)."""
    return typestore().serialize_cdr(msg, msg.__msgtype__)


def decode(data: bytes | bytearray | memoryview, name: str) -> Any:
    """Decode CDR bytes as message type `name`; anything malformed raises DecodeError."""
    try:
        return typestore().deserialize_cdr(data, name)
    except Exception as exc:  # rosbags raises several types on truncated or garbled input
        raise DecodeError(f"payload does not decode as {name}: {type(exc).__name__}: {exc}") from exc


@lru_cache(maxsize=None)
def type_hash(name: str) -> str:
    """The RIHS01 type hash of 'pkg/msg/Name' (REP 2011: sha256 of its type description, as
    rosidl computes it), e.g. 'RIHS01_df66...1a18' for std_msgs/msg/String."""
    return typestore().hash_rihs01(name)


@lru_cache(maxsize=None)
def schema_text(name: str) -> str:
    """The ros2msg schema text (with dependencies) that MCAP and Foxglove expect."""
    text, _ = typestore().generate_msgdef(name, ros_version=2)
    return text


# --- helpers to build and read the common messages

_ENCODINGS = {  # ROS image encoding -> (numpy dtype, channels)
    "rgb8": (np.uint8, 3),
    "bgr8": (np.uint8, 3),
    "mono8": (np.uint8, 1),
    "mono16": (np.uint16, 1),
    "16UC1": (np.uint16, 1),
    "32FC1": (np.float32, 1),
    "32SC1": (np.int32, 1),
    "8UC1": (np.uint8, 1),
}


def stamp(t: float):
    sec = int(np.floor(t))
    return msgtype("builtin_interfaces/msg/Time")(sec=sec, nanosec=int(round((t - sec) * 1e9)) % 1_000_000_000)


def seconds(time_msg) -> float:
    return time_msg.sec + time_msg.nanosec * 1e-9


def header(t: float, frame_id: str = ""):
    return msgtype("std_msgs/msg/Header")(stamp=stamp(t), frame_id=frame_id)


def image_from_array(array: np.ndarray, encoding: str, t: float = 0.0, frame_id: str = ""):
    """A sensor_msgs/Image holding `array` (HxW or HxWxC) without reformatting it."""
    dtype, channels = _ENCODINGS[encoding]
    array = np.ascontiguousarray(array, dtype=dtype)
    if array.ndim not in (2, 3) or (array.shape[2] if array.ndim == 3 else 1) != channels:
        raise ValueError(f"{encoding} needs {channels} channel(s), got shape {array.shape}")
    height, width = array.shape[:2]
    return msgtype("sensor_msgs/msg/Image")(
        header=header(t, frame_id), height=height, width=width, encoding=encoding,
        is_bigendian=0, step=width * channels * array.itemsize, data=array.reshape(-1).view(np.uint8),
    )


def array_from_image(image) -> np.ndarray:
    """A read-only numpy view of an Image's pixels; malformed images raise DecodeError."""
    if image.encoding not in _ENCODINGS:
        raise DecodeError(f"unsupported image encoding {image.encoding!r}")
    dtype, channels = _ENCODINGS[image.encoding]
    itemsize = np.dtype(dtype).itemsize
    expected = image.height * image.width * channels * itemsize
    if image.step != image.width * channels * itemsize or len(image.data) != expected:
        raise DecodeError(
            f"image {image.width}x{image.height} {image.encoding}: step {image.step} and "
            f"{len(image.data)} bytes do not match (expected {expected})"
        )
    pixels = np.frombuffer(image.data, dtype=dtype)
    shape = (image.height, image.width) if channels == 1 else (image.height, image.width, channels)
    return pixels.reshape(shape)


def camera_info(width: int, height: int, fx: float, fy: float, cx: float, cy: float,
                t: float = 0.0, frame_id: str = ""):
    """A pinhole CameraInfo without distortion."""
    return msgtype("sensor_msgs/msg/CameraInfo")(
        header=header(t, frame_id), height=height, width=width, distortion_model="plumb_bob",
        d=np.zeros(5), k=np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1.0]),
        r=np.eye(3).reshape(-1), p=np.array([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1.0, 0]),
        binning_x=0, binning_y=0,
        roi=msgtype("sensor_msgs/msg/RegionOfInterest")(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )


def pose(position, quaternion_xyzw):
    geo = "geometry_msgs/msg/"
    x, y, z = (float(v) for v in position)
    qx, qy, qz, qw = (float(v) for v in quaternion_xyzw)
    return msgtype(geo + "Pose")(position=msgtype(geo + "Point")(x=x, y=y, z=z),
                                 orientation=msgtype(geo + "Quaternion")(x=qx, y=qy, z=qz, w=qw))
