"""The coordinator's step object around the cycle machine (pure: no Zenoh): who is alive, when to
start, the operator's commands, and the machine's actions as the messages of the keys they go on.
The process shell (service.py) only wires keys to these methods."""
from __future__ import annotations

import numpy as np

from crane import description as desc
from runtime import MalformedMessage
from schemas import codec, frames

from .machine import (CycleCommandOut, CycleMachine, Event, Inventory, MapUpdate, MotionCommand,
                      RenderCommand)
from .settings import Settings

ACTUATED = frozenset(desc.ACTUATED_JOINTS)

T = codec.msgtype


def motion_grasp(command: MotionCommand):
    """The request's Grasp: the grasp itself, or an unload's drop point / a look's slew in it."""
    if command.grasp is not None:
        return command.grasp
    x, y, z = command.point
    return T("loader_msgs/msg/Grasp")(
        header=codec.header(0.0), position=T("geometry_msgs/msg/Point")(x=float(x), y=float(y), z=float(z)),
        yaw=float(command.yaw), quality=0.0, image_x=0.0, image_y=0.0, image_angle=0.0, image_length=0.0,
        cluster_id=0, request_id=0)


def message_of(action, now: float) -> tuple[str, object]:
    """The key and message for one of the machine's actions."""
    if isinstance(action, Event):
        return "cycle_events", T("loader_msgs/msg/CycleEvent")(
            header=codec.header(now), cycle=action.cycle, from_state=action.from_state,
            to_state=action.to_state, kind=action.kind, reason=action.reason, attempt=action.attempt)
    if isinstance(action, RenderCommand):
        return "render_request", T("loader_msgs/msg/RenderRequest")(
            header=codec.header(now, frames.BASE), request_id=action.request_id, cluster=action.cluster)
    if isinstance(action, MotionCommand):
        return "motion_request", T("loader_msgs/msg/MotionRequest")(
            header=codec.header(now, frames.BASE), request_id=action.request_id, action=action.action,
            grasp=motion_grasp(action), return_slew=float(action.return_slew))
    if isinstance(action, MapUpdate):
        return "yard_map", action.message
    if isinstance(action, CycleCommandOut):
        return "cycle_command", T("loader_msgs/msg/CycleCommand")(
            header=codec.header(now), command=action.command, cycle=action.cycle)
    if isinstance(action, Inventory):
        return "inventory", T("loader_msgs/msg/Inventory")(
            header=codec.header(now), cycles=action.cycles, grasps_attempted=action.grasps_attempted,
            grasps_succeeded=action.grasps_succeeded, logs_loaded=action.logs_loaded,
            cycle_times=np.asarray(action.cycle_times, dtype=np.float64))
    raise TypeError(f"not a coordinator action: {action!r}")


class Coordinator:
    """The machine, plus the services' liveliness: the cycle starts (autostart) once every needed
    service is live, and a step whose service comes back after a restart is retried at once."""

    def __init__(self, settings: Settings, inventory, first_request_id: int, needed: set[str]):
        self.machine = CycleMachine(settings, inventory, first_request_id=first_request_id)
        self.needed = set(needed)
        self.alive: set[str] = set()
        self.lost: set[str] = set()
        self.started = not settings.autostart

    def control(self, command: str, now: float) -> list:
        commands = {"start": self.machine.start, "stop": self.machine.stop, "pause": self.machine.pause,
                    "resume": self.machine.resume}
        if command not in commands:   # counted as malformed, and logged (at most once a second)
            raise MalformedMessage(f"unknown cycle_control command {command!r} ({' | '.join(commands)})")
        return commands[command](now)

    def liveliness(self, name: str, present: bool, now: float) -> tuple[list, str]:
        """A service's token appeared or went: the machine's actions, and "lost" / "back" / ""."""
        if not present:
            self.alive.discard(name)
            self.lost.add(name)
            return [], "lost"
        self.alive.add(name)
        if name in self.lost:
            self.lost.discard(name)
            return self.machine.on_service_back(name, now), "back"
        return [], ""

    def tick(self, now: float) -> list:
        actions = []
        if not self.started and self.needed <= self.alive:
            self.started = True
            actions += self.machine.start(now)
        return actions + self.machine.tick(now)

    def joint_states(self, msg, now: float) -> list:
        """The measured slew and rotator (which view a frame was taken from, which way the tongs
        point) and every joint (where the grasp centre is); no actions."""
        if "slew" in msg.name and len(msg.position) == len(msg.name):
            names = list(msg.name)
            joints = dict(zip(names, map(float, msg.position)))
            self.machine.on_slew(joints["slew"], joints.get("rotator"),
                                 joints if ACTUATED <= joints.keys() else None)
        return []
