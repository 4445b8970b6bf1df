"""Cycle coordinator service: runs the loading state machine over the pipeline's keys.

It watches the liveliness tokens of the services: when one that the current step depends on
comes back after a restart, the step is retried at once (its request sent again).
"""
from __future__ import annotations

import threading
import time

import numpy as np
import zenoh

from runtime import MalformedMessage, Service
from schemas import codec, frames, keys, processes

from .machine import (CycleCommandOut, CycleMachine, Event, Inventory, MapUpdate, MotionCommand,
                      RenderCommand)
from .settings import Settings
from .state_file import load_inventory, save_inventory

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


def main(argv=None):
    svc = Service("coordinator", Settings, argv)
    s = svc.settings
    inventory, problem = load_inventory(s.state_file)
    if problem:  # a torn or corrupt file: count from zero rather than die or guess
        svc.log.error("state file refused, starting a fresh inventory",
                      extra={"state_file": s.state_file, "reason": problem})
    # Request ids from the wall clock: a restarted coordinator never reuses an old one.
    machine = CycleMachine(s, inventory, first_request_id=time.time_ns() // 1_000_000)
    lock = threading.RLock()
    outs = {name: svc.publisher(name) for name in
            ("cycle_events", "render_request", "motion_request", "cycle_command", "inventory", "yard_map")}
    needed = set(processes.lookup("coordinator").needs)   # the process table's
    if s.verify_source == "grapple_state":
        needed.add("counting")
    alive: set[str] = set()
    lost: set[str] = set()
    autostarted = [not s.autostart]

    def publish(actions) -> None:
        now = svc.clock.now()
        for a in actions:
            if isinstance(a, Event):
                outs["cycle_events"].put(T("loader_msgs/msg/CycleEvent")(
                    header=codec.header(now), cycle=a.cycle, from_state=a.from_state,
                    to_state=a.to_state, kind=a.kind, reason=a.reason, attempt=a.attempt))
                level = svc.log.warning if a.kind in ("abort", "timeout") else svc.log.info
                level("cycle " + a.kind, extra={"cycle": a.cycle, "from": a.from_state,
                                                "to": a.to_state, "reason": a.reason})
            elif isinstance(a, RenderCommand):
                outs["render_request"].put(T("loader_msgs/msg/RenderRequest")(
                    header=codec.header(now, frames.BASE), request_id=a.request_id, cluster=a.cluster))
            elif isinstance(a, MotionCommand):
                outs["motion_request"].put(T("loader_msgs/msg/MotionRequest")(
                    header=codec.header(now, frames.BASE), request_id=a.request_id, action=a.action,
                    grasp=motion_grasp(a), return_slew=float(a.return_slew)))
            elif isinstance(a, MapUpdate):
                outs["yard_map"].put(a.message)
            elif isinstance(a, CycleCommandOut):
                outs["cycle_command"].put(T("loader_msgs/msg/CycleCommand")(
                    header=codec.header(now), command=a.command, cycle=a.cycle))
            elif isinstance(a, Inventory):
                outs["inventory"].put(T("loader_msgs/msg/Inventory")(
                    header=codec.header(now), cycles=a.cycles, grasps_attempted=a.grasps_attempted,
                    grasps_succeeded=a.grasps_succeeded, logs_loaded=a.logs_loaded,
                    cycle_times=np.asarray(a.cycle_times, dtype=np.float64)))
                save_inventory(s.state_file, a)

    def feed(method):
        def handler(msg) -> None:
            with lock:
                publish(method(msg, svc.clock.now()))
        return handler

    def on_control(msg) -> None:
        commands = {"start": machine.start, "stop": machine.stop, "pause": machine.pause,
                    "resume": machine.resume}
        if msg.command not in commands:   # counted as malformed, and logged (at most once a second)
            raise MalformedMessage(f"unknown cycle_control command {msg.command!r} ({' | '.join(commands)})")
        with lock:
            publish(commands[msg.command](svc.clock.now()))

    def on_liveliness(sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        with lock:
            if sample.kind == zenoh.SampleKind.DELETE:
                alive.discard(name)
                lost.add(name)
                svc.log.warning("service lost", extra={"service": name, "state": machine.state})
            else:
                alive.add(name)
                if name in lost:
                    lost.discard(name)
                    svc.log.info("service back", extra={"service": name, "state": machine.state})
                    publish(machine.on_service_back(name, svc.clock.now()))

    def tick() -> None:
        with lock:
            if not autostarted[0] and needed <= alive:
                autostarted[0] = True
                publish(machine.start(svc.clock.now()))
            publish(machine.tick(svc.clock.now()))

    svc.subscribe("logs", feed(machine.on_logs), latest=True)
    svc.subscribe("clusters", feed(machine.on_clusters), latest=True)
    svc.subscribe("virtual_depth", feed(machine.on_virtual_depth), raw=False)
    svc.subscribe("grasp", feed(machine.on_grasp))
    svc.subscribe("motion_status", feed(machine.on_motion_status))
    svc.subscribe("grapple_state", feed(machine.on_grapple_state), latest=True)
    svc.subscribe("cycle_control", on_control)

    def on_joint_states(msg) -> None:
        if "slew" in msg.name and len(msg.position) == len(msg.name):
            names = list(msg.name)
            rotator = float(msg.position[names.index("rotator")]) if "rotator" in names else None
            with lock:
                machine.on_slew(float(msg.position[names.index("slew")]), rotator)

    svc.subscribe("joint_states", on_joint_states, latest=True)
    token_expr = keys.lookup("alive").format(service="*")
    svc.session.liveliness().declare_subscriber(token_expr, on_liveliness, history=True)
    svc.every(0.25, tick, name="cycle")
    svc.run()
