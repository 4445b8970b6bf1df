"""The CAN bridge case's inputs, scripted (the bridge's behaviour does not depend on a yard):

    python recordings/can_bridge/inputs.py recordings/can_bridge/can_bridge.mcap
    python -m runtime.recording make-case recordings/can_bridge     # the outputs, with case.toml

Home, a move of every joint in steps, a setpoint past Table 4.2 (clamped), the tongs closed and
opened, the e-stop engaged (a setpoint while it holds is not followed) and reset, and the way back.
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
    sequence = [("joint_setpoints", setpoint(0, HOME)), ("joint_setpoints", setpoint(0, HOME))]
    for k in range(1, 5):
        sequence.append(("joint_setpoints", setpoint(0, (0.1 * k, 1.2 - 0.05 * k, -0.6 + 0.04 * k,
                                                         0.13 + 0.1 * k, 0.2 * k))))
    sequence.append(("joint_setpoints", setpoint(0, (0.4, 1.0, -0.44, 5.0, 0.8))))   # telescope past its range
    sequence.append(("grapple_command", codec.msgtype("loader_msgs/msg/GrappleCommand")(header=codec.header(0), command=1)))
    sequence.append(("grapple_command", codec.msgtype("loader_msgs/msg/GrappleCommand")(header=codec.header(0), command=0)))
    estop = codec.msgtype("loader_msgs/msg/EStop")
    sequence.append(("estop", estop(header=codec.header(0), engaged=True, reason="replay")))
    sequence.append(("joint_setpoints", setpoint(0, (0.2, 1.1, -0.5, 0.3, 0.4))))     # held: not followed
    sequence.append(("estop", estop(header=codec.header(0), engaged=False, reason="replay")))
    sequence += [("joint_setpoints", setpoint(0, (0.2, 1.1, -0.5, 0.3, 0.4))), ("joint_setpoints", setpoint(0, HOME))]
    writer = McapWriter(path)
    for i, (name, msg) in enumerate(sequence):
        key = keys.lookup(name)
        t = (i + 1) * 1_000_000_000
        writer.add_message(writer.key_channel(key, key.expr), t, t, bytes(codec.encode(msg)))
    writer.finish()
    print(f"wrote {path}: {len(sequence)} inputs")


if __name__ == "__main__":
    main(sys.argv[1])
