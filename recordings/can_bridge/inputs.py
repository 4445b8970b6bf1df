"""The CAN bridge case's inputs, scripted (the bridge's behaviour does not depend on a yard):

    python recordings/can_bridge/inputs.py recordings/can_bridge/can_bridge.mcap
    python -m runtime.recording make-case recordings/can_bridge     # the outputs, with case.toml

Home, a setpoint past Table 4.2 (clamped), a move of every joint in steps, the tongs closed and
opened, the e-stop engaged (a setpoint while it holds is not followed) and reset, the way back,
and a last setpoint that jumps too far to be followed.
"""
from __future__ import annotations

import sys

import numpy as np

from runtime.recording.mcapfile import McapWriter
from schemas import codec, keys

JOINTS = ("slew", "main_boom", "outer_boom", "telescope", "rotator")
HOME = (0.0, 1.2, -0.6, 0.13, 0.0)


def setpoint(t: float, position) -> object:
    return codec.msgtype("sensor_msgs/msg/JointState")(
        header=codec.header(t), name=list(JOINTS), position=np.array(position, float),
        velocity=np.zeros(5), effort=np.zeros(0))


def main(path: str) -> None:
    # the devices start at HOME (case.toml's companion), and no setpoint jumps more than the
    # bridge's max_setpoint_jump (0.3) from the one before it
    sp = lambda *q: ("joint_setpoints", setpoint(0, q))
    grapple = codec.msgtype("loader_msgs/msg/GrappleCommand")
    estop = codec.msgtype("loader_msgs/msg/EStop")
    sequence = [sp(*HOME), sp(*HOME),
                sp(0.0, 1.45, -0.6, 0.13, 0.0),                 # main_boom past Table 4.2: clamped to 1.309
                sp(0.1, 1.25, -0.55, 0.23, 0.2), sp(0.2, 1.15, -0.5, 0.33, 0.4), sp(0.3, 1.05, -0.45, 0.43, 0.6),
                ("grapple_command", grapple(header=codec.header(0), command=1)),
                ("grapple_command", grapple(header=codec.header(0), command=0)),
                ("estop", estop(header=codec.header(0), engaged=True, reason="replay")),
                sp(0.35, 1.0, -0.42, 0.5, 0.7),                 # while the e-stop holds: not followed
                ("estop", estop(header=codec.header(0), engaged=False, reason="replay")),
                sp(0.35, 1.0, -0.42, 0.5, 0.7), sp(0.15, 1.1, -0.5, 0.3, 0.4),
                sp(*HOME)]                                      # rotator 0.4 back: more than 0.3, refused
    writer = McapWriter(path)
    for i, (name, msg) in enumerate(sequence):
        key = keys.lookup(name)
        t = (i + 1) * 1_000_000_000
        writer.add_message(writer.key_channel(key, key.expr), t, t, bytes(codec.encode(msg)))
    writer.finish()
    print(f"wrote {path}: {len(sequence)} inputs")


if __name__ == "__main__":
    main(sys.argv[1])
