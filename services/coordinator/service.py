"""Cycle coordinator service: runs the loading state machine over the pipeline's keys.

It watches the liveliness tokens of the services: when one that the current step depends on
comes back after a restart, the step is retried at once (its request sent again). The logic is
in node.py (Coordinator) and machine.py (CycleMachine); this shell wires keys to them.
"""
from __future__ import annotations

import threading
import time

import zenoh

from runtime import Service
from schemas import keys, processes

from .machine import Event, Inventory
from .node import Coordinator, message_of
from .settings import Settings
from .state_file import load_inventory, save_inventory


def main(argv=None):
    svc = Service("coordinator", Settings, argv)
    s = svc.settings
    inventory, problem = load_inventory(s.state_file)
    if problem:  # a torn or corrupt file: count from zero rather than die or guess
        svc.log.error("state file refused, starting a fresh inventory",
                      extra={"state_file": s.state_file, "reason": problem})
    needed = set(processes.lookup("coordinator").needs)   # the process table's
    if s.verify_source == "grapple_state":
        needed.add("counting")
    # Request ids from the wall clock: a restarted coordinator never reuses an old one.
    node = Coordinator(s, inventory, s.first_request_id or time.time_ns() // 1_000_000, needed)
    lock = threading.RLock()
    outs = {name: svc.publisher(name) for name in
            ("cycle_events", "render_request", "motion_request", "cycle_command", "inventory", "yard_map")}

    def publish(actions) -> None:
        now = svc.clock.now()
        for a in actions:
            key, msg = message_of(a, now)
            outs[key].put(msg)
            if isinstance(a, Event):
                level = svc.log.warning if a.kind in ("abort", "timeout") else svc.log.info
                level("cycle " + a.kind, extra={"cycle": a.cycle, "from": a.from_state, "to": a.to_state,
                                                "reason": a.reason})
            elif isinstance(a, Inventory):
                save_inventory(s.state_file, a)

    def locked(step):
        def handler(*args) -> None:
            with lock:
                publish(step(*args, svc.clock.now()))
        return handler

    def on_liveliness(sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        with lock:
            actions, change = node.liveliness(name, sample.kind != zenoh.SampleKind.DELETE, svc.clock.now())
            if change:
                (svc.log.warning if change == "lost" else svc.log.info)(
                    f"service {change}", extra={"service": name, "state": node.machine.state})
            publish(actions)

    m = node.machine
    svc.subscribe("logs", locked(m.on_logs), latest=True)
    svc.subscribe("clusters", locked(m.on_clusters), latest=True)
    svc.subscribe("virtual_depth", locked(m.on_virtual_depth))
    svc.subscribe("grasp", locked(m.on_grasp))
    svc.subscribe("motion_status", locked(m.on_motion_status))
    svc.subscribe("grapple_state", locked(m.on_grapple_state), latest=True)
    control = locked(node.control)
    svc.subscribe("cycle_control", lambda msg: control(msg.command))
    svc.subscribe("joint_states", locked(node.joint_states), latest=True)
    svc.session.liveliness().declare_subscriber(keys.lookup("alive").format(service="*"), on_liveliness, history=True)
    svc.every(0.25, locked(node.tick), name="cycle")
    svc.run()
