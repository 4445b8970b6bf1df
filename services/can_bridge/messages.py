"""Zenoh messages <-> joint dictionaries (pure)."""
from __future__ import annotations

import math
from typing import Iterable, Mapping

import numpy as np

from schemas import codec, frames


def setpoint_positions(msg, actuated: tuple[str, ...], known: Iterable[str]) -> dict[str, float]:
    """Actuated joint positions from a sensor_msgs/JointState setpoint.

    Raises ValueError (with the reason) for a message the bridge must refuse: names and positions
    of different length, a repeated or unknown joint name, a missing actuated joint, a non-finite
    value. Known crane joints that are not actuated (passive, tongs) are ignored.
    """
    names = list(msg.name)
    positions = list(msg.position)
    if len(names) != len(positions):
        raise ValueError(f"{len(names)} names but {len(positions)} positions")
    if len(set(names)) != len(names):
        raise ValueError(f"repeated joint name in {names}")
    known = set(known)
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ValueError(f"unknown joint {unknown[0]!r}")
    missing = [j for j in actuated if j not in names]
    if missing:
        raise ValueError(f"no setpoint for {', '.join(missing)}")
    values = dict(zip(names, positions))
    out = {}
    for joint in actuated:
        value = float(values[joint])
        if not math.isfinite(value):
            raise ValueError(f"{joint} setpoint is {value}")
        out[joint] = value
    return out


def joint_state(t: float, positions: Mapping[str, float], velocities: Mapping[str, float]):
    """sensor_msgs/JointState of the given joints (in the order given), no effort."""
    names = list(positions)
    return codec.msgtype("sensor_msgs/msg/JointState")(
        header=codec.header(t, frames.BASE),
        name=names,
        position=np.array([positions[j] for j in names], dtype=np.float64),
        velocity=np.array([velocities.get(j, 0.0) for j in names], dtype=np.float64),
        effort=np.zeros(0, dtype=np.float64),
    )


def fault(t: float, code: str, detail: str, active: bool, subject: str = ""):
    return codec.msgtype("loader_msgs/msg/Fault")(
        header=codec.header(t, ""), source="can_bridge", code=code, subject=subject, detail=detail,
        active=active)
