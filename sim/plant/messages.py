"""Plant state to messages (pure functions; the service shell only puts them)."""
from __future__ import annotations

import numpy as np

from cameras import quaternion_from_rotation
from schemas import codec, frames

from .plant import CameraFrame, GrappleTruth, LogState


def clock_message(t: float):
    return codec.msgtype("rosgraph_msgs/msg/Clock")(clock=codec.stamp(t))


def camera_info(frame: CameraFrame):
    k = frame.intrinsics
    info = codec.camera_info(k.width, k.height, k.fx, k.fy, k.cx, k.cy, frame.stamp, frames.CRANE_CAMERA_OPTICAL)
    if frame.window is not None:
        # The crop of the full crane frame this view corresponds to (pixels of that frame).
        u0, v0, side = frame.window
        info.roi = codec.msgtype("sensor_msgs/msg/RegionOfInterest")(
            x_offset=int(round(u0)), y_offset=int(round(v0)), height=int(round(side)),
            width=int(round(side)), do_rectify=False)
    return info


def rgbd_message(frame: CameraFrame):
    return codec.msgtype("loader_msgs/msg/RgbdFrame")(
        header=codec.header(frame.stamp, frames.CRANE_CAMERA_OPTICAL),
        rgb=codec.image_from_array(frame.rgb, "rgb8", frame.stamp, frames.CRANE_CAMERA_OPTICAL),
        depth=codec.image_from_array(frame.depth, "32FC1", frame.stamp, frames.CRANE_CAMERA_OPTICAL),
        info=camera_info(frame))


def segmentation_message(frame: CameraFrame, encoding: str):
    dtype = np.int32 if encoding == "32SC1" else np.uint8
    return codec.image_from_array(frame.segmentation.astype(dtype), encoding, frame.stamp,
                                  frames.CRANE_CAMERA_OPTICAL)


def logs_message(logs: list[LogState], t: float):
    log_type = codec.msgtype("loader_msgs/msg/Log")
    out = []
    for log in logs:
        roll, pitch, yaw = log.rpy
        out.append(log_type(id=log.id, pose=codec.pose(log.position,
                                                       quaternion_from_rotation(log.rotation)),
                            roll=roll, pitch=pitch, yaw=yaw, length=float(log.length),
                            diameter=float(log.diameter), confidence=1.0, visible_fraction=1.0))
    return codec.msgtype("loader_msgs/msg/LogArray")(header=codec.header(t, frames.BASE), logs=out)


def grapple_message(truth: GrappleTruth, t: float):
    return codec.msgtype("loader_msgs/msg/GrappleState")(
        header=codec.header(t, frames.BASE), opening_cm=float(truth.opening_cm),
        opening_confidence=1.0, log_count=truth.count, count_confidence=1.0,
        count_probabilities=np.zeros(0))


def joints_message(positions: dict[str, float], velocities: dict[str, float], t: float):
    names = list(positions)
    return codec.msgtype("sensor_msgs/msg/JointState")(
        header=codec.header(t, frames.BASE), name=names,
        position=np.array([positions[n] for n in names], dtype=np.float64),
        velocity=np.array([velocities[n] for n in names], dtype=np.float64),
        effort=np.zeros(0))
