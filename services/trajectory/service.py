"""Trajectory service: motion_request -> planned, timed motion streamed as joint_setpoints.

Setpoints go out at the control rate on the service clock, always: the planned motion while one
runs, else the last position held (the CAN bridge holds the crane when setpoints stop). The logic
is in node.py (Trajectory); this shell wires keys, a planning thread and the control timer to it.
"""
from __future__ import annotations

import queue

import zenoh

from runtime import Service
from runtime.realtime import run_realtime
from schemas import keys

from .node import Trajectory, status_message
from .settings import Settings


def main(argv=None):
    svc = Service("trajectory", Settings, argv)
    s = svc.settings
    if s.realtime_priority > 0:
        try:   # every thread, those started later included (they share the GIL)
            run_realtime(s.realtime_priority)
        except OSError as exc:
            svc.log.warning("real-time scheduling refused; running at normal priority", extra={"error": str(exc)})
    node = Trajectory(s)
    outs = {name: svc.publisher(name) for name in
            ("joint_setpoints", "grapple_command", "motion_status", "planned_trajectory")}
    requests: queue.Queue = queue.Queue()

    def publish(messages) -> None:
        for key, msg in messages:
            outs[key].put(msg)
            if key == "motion_status" and msg.state in ("refused", "failed"):
                svc.log.warning("motion " + msg.state, extra={"request": int(msg.request_id), "reason": msg.reason})
            elif key == "planned_trajectory" and len(msg.points):
                t = msg.points[-1].time_from_start
                svc.log.info("motion planned", extra={"duration_s": round(t.sec + 1e-9 * t.nanosec, 2)})

    def on_request(msg) -> None:
        refused = node.refusal(msg, svc.clock.now())
        if refused is not None:
            publish([("motion_status", refused)])
        else:
            requests.put(msg)

    def planning_worker() -> None:
        svc.clock.wait_started()   # the joint_states wait is timed on the clock: not from its 0
        while not svc.stopping.is_set():
            try:
                msg = requests.get(timeout=0.1)
            except queue.Empty:
                continue
            try:
                publish(node.plan(msg, svc.clock.now, svc.clock.sleep, svc.stopping.is_set))
            except Exception as exc:   # a bug must not leave the coordinator waiting forever
                svc.counters.errors += 1
                svc.log.exception("planning failed", extra={"request": int(msg.request_id)})
                publish([("motion_status", status_message(msg, "", "failed", f"internal error: {exc}",
                                                          svc.clock.now()))])

    def control_tick() -> None:
        messages, warning = node.control(svc.clock.now())
        if warning:
            svc.log.warning(warning)
        publish(messages)

    svc.subscribe("joint_states", lambda msg: node.on_joint_states(msg, svc.clock.now()))
    svc.subscribe("motion_request", on_request)
    svc.subscribe("crane_faults", node.on_fault)
    svc.session.liveliness().declare_subscriber(
        keys.lookup("alive").format(service="can_bridge"),
        lambda sample: node.bridge_lost() if sample.kind == zenoh.SampleKind.DELETE else None)
    svc.thread(planning_worker, name="planning")
    svc.every(1.0 / s.control_rate_hz, control_tick, name="control")
    svc.run()
