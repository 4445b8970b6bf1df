"""Trajectory service: motion_request -> planned, timed motion streamed as joint_setpoints.

Setpoints go out at the control rate on the service clock, always: the planned motion while one
runs, else the last position held (the CAN bridge holds the crane when setpoints stop).
"""
from __future__ import annotations

import queue
import threading

import numpy as np
import zenoh

from crane import description as desc
from runtime import MalformedMessage, Service
from schemas import codec, frames, keys
from runtime.realtime import run_realtime

from .executor import Executor
from .motions import ACTIONS, MotionPlanner, RefusedError, Step
from .settings import Settings
from .timing import joint_trajectory_points

JOINTS = desc.ACTUATED_JOINTS
# A motion starts from the measured joints only if they are this fresh, s (service clock).
JOINT_STATE_MAX_AGE_S = 1.0
# Idle and the crane this far from the held setpoint (rad or m): something else moved it (a
# plant reset, a manual override); hold where it is rather than drive it back.
RESYNC_DEVIATION = 0.25
# crane_faults codes during which the CAN bridge holds the crane (services/can_bridge/safety.py).
HOLDING_FAULTS = ("stale_setpoint", "heartbeat_lost", "estop", "setpoint_jump", "bus_error")


class BridgeHolds:
    """Which holding faults the CAN bridge reports active, from each Fault's code and subject
    (heartbeat_lost per node, the others once per code)."""

    def __init__(self):
        self.active: dict[str, set[str]] = {}

    def update(self, code: str, subject: str, active: bool) -> None:
        if code not in HOLDING_FAULTS:
            return
        what = subject or code
        if active:
            self.active.setdefault(code, set()).add(what)
        else:
            self.active.get(code, set()).discard(what)

    def clear(self) -> None:
        self.active.clear()

    def reason(self) -> str:
        """"" when the bridge follows; else the active faults."""
        return ", ".join(f"{code} {', '.join(sorted(w))}" if code == "heartbeat_lost" else code
                         for code, w in sorted(self.active.items()) if w)


def trajectory_message(steps: list[Step], t: float, dt: float):
    """All the steps' paths as one trajectory_msgs/JointTrajectory (waits appear as holds)."""
    Point = codec.msgtype("trajectory_msgs/msg/JointTrajectoryPoint")
    Duration = codec.msgtype("builtin_interfaces/msg/Duration")
    points, offset = [], 0.0
    for step in steps:
        if step.path is not None:
            for ts, pos, vel in joint_trajectory_points(step.path, dt):
                stamp = codec.stamp(offset + ts)
                points.append(Point(positions=np.asarray(pos, float), velocities=np.asarray(vel, float),
                                    accelerations=np.zeros(0), effort=np.zeros(0),
                                    time_from_start=Duration(sec=stamp.sec, nanosec=stamp.nanosec)))
            offset += step.path.duration
        offset += step.wait_s
    return codec.msgtype("trajectory_msgs/msg/JointTrajectory")(
        header=codec.header(t, frames.BASE), joint_names=list(JOINTS), points=points)


def main(argv=None):
    svc = Service("trajectory", Settings, argv)
    s = svc.settings
    if s.realtime_priority > 0:
        try:   # every thread, those started later included (they share the GIL)
            run_realtime(s.realtime_priority)
        except OSError as exc:
            svc.log.warning("real-time scheduling refused; running at normal priority", extra={"error": str(exc)})
    planner = MotionPlanner(s)
    setpoints = svc.publisher("joint_setpoints")
    grapple_out = svc.publisher("grapple_command")
    status_out = svc.publisher("motion_status")
    plan_out = svc.publisher("planned_trajectory")
    JointState = codec.msgtype("sensor_msgs/msg/JointState")
    MotionStatus = codec.msgtype("loader_msgs/msg/MotionStatus")
    GrappleCommand = codec.msgtype("loader_msgs/msg/GrappleCommand")

    lock = threading.Lock()
    state = {"measured": None, "measured_at": -1.0, "hold": None, "executor": None, "request": None}
    requests: queue.Queue = queue.Queue()

    def status(request, phase: str, st: str, reason: str = "") -> None:
        status_out.put(MotionStatus(header=codec.header(svc.clock.now(), frames.BASE),
                                    request_id=request.request_id, action=request.action,
                                    phase=phase, state=st, reason=reason))
        if st in ("refused", "failed"):
            svc.log.warning("motion " + st, extra={"request": int(request.request_id), "reason": reason})

    known: dict[str, float] = {}
    holds = BridgeHolds()

    def on_fault(msg) -> None:
        with lock:
            holds.update(msg.code, msg.subject, bool(msg.active))

    def on_joint_states(msg) -> None:
        # The CAN bridge may report a subset of the joints (one encoder's PDO): merge by name.
        if len(msg.position) != len(msg.name):
            raise MalformedMessage(f"joint_states has {len(msg.name)} names, {len(msg.position)} positions")
        update = {n: float(v) for n, v in zip(msg.name, msg.position) if n in JOINTS}
        if not all(np.isfinite(v) for v in update.values()):
            raise MalformedMessage("joint_states has non-finite positions")
        with lock:
            known.update(update)
            if len(known) < len(JOINTS):
                return
            q = np.array([known[j] for j in JOINTS], float)
            state["measured"], state["measured_at"] = q, svc.clock.now()
            if state["hold"] is None:
                state["hold"] = q.copy()

    def on_request(msg) -> None:
        if msg.action not in ACTIONS:
            status(msg, "", "refused", f"unknown action {msg.action!r} ({' | '.join(ACTIONS)})")
            return
        requests.put(msg)

    def abort_current(reason: str) -> None:
        with lock:
            executor, request = state["executor"], state["request"]
            state["executor"] = state["request"] = None
            if executor is not None:   # hold where the stream is, not where the motion started
                state["hold"] = executor.setpoint
        if executor is not None and not executor.finished:
            status(request, executor.phase, "failed", reason)

    def plan_and_start(msg) -> None:
        if msg.action == "stop":
            abort_current(f"stopped by request {msg.request_id}")
            status(msg, "done", "done")
            return
        start = None
        waited_from = svc.clock.now()
        while start is None and not svc.stopping.is_set():
            with lock:
                fresh = svc.clock.now() - state["measured_at"] <= JOINT_STATE_MAX_AGE_S
                start = state["measured"] if fresh else None
            if start is None:
                if svc.clock.now() - waited_from > svc.settings.joint_states_wait_s:
                    status(msg, "", "refused", f"no fresh joint_states from the CAN bridge "
                                               f"within {svc.settings.joint_states_wait_s:.0f} s")
                    return
                svc.clock.sleep(0.05)
        abort_current(f"preempted by request {msg.request_id} ({msg.action})")
        g = msg.grasp.position
        try:
            steps = planner.plan(msg.action, start, (g.x, g.y, g.z), float(msg.grasp.yaw), float(msg.return_slew))
        except RefusedError as exc:
            status(msg, "", "refused", str(exc))
            return
        plan_out.put(trajectory_message(steps, svc.clock.now(), 1.0 / s.control_rate_hz))
        with lock:
            state["executor"] = Executor(steps, svc.clock.now(), start, s.tracking_tolerance,
                                         s.tracking_timeout_s, s.max_advance_s, s.lag_slow, s.lag_stop)
            state["request"] = msg
            state["hold"] = start.copy()
        svc.log.info("motion planned", extra={"request": int(msg.request_id), "action": msg.action,
                                              "duration_s": round(state["executor"].total_duration, 2)})

    def planning_worker() -> None:
        while not svc.stopping.is_set():
            try:
                msg = requests.get(timeout=0.1)
            except queue.Empty:
                continue
            try:
                plan_and_start(msg)
            except Exception as exc:   # a bug must not leave the coordinator waiting forever
                svc.counters.errors += 1
                svc.log.exception("planning failed", extra={"request": int(msg.request_id)})
                status(msg, "", "failed", f"internal error: {exc}")

    def control_tick() -> None:
        now = svc.clock.now()
        with lock:
            executor, request, measured = state["executor"], state["request"], state["measured"]
            if executor is None:
                hold = state["hold"]
                if hold is None:
                    return            # nothing measured yet: nothing to hold
                if measured is not None and np.max(np.abs(measured - hold)) > RESYNC_DEVIATION:
                    svc.log.warning("crane moved while idle: holding the measured position",
                                    extra={"held": hold.round(3).tolist(), "measured": measured.round(3).tolist()})
                    hold = state["hold"] = measured.copy()
                position, velocity, tick = hold, np.zeros(len(JOINTS)), None
            else:
                tick = executor.tick(now, measured, holds.reason())
                position, velocity = tick.position, tick.velocity
                state["hold"] = executor.hold
                if tick.done or tick.failure:
                    state["executor"] = state["request"] = None
                    # a failed motion stops where its setpoint is (a stall keeps it mid-path)
                    state["hold"] = np.asarray(position, float).copy()
        setpoints.put(JointState(header=codec.header(now, frames.BASE), name=list(JOINTS),
                                 position=np.asarray(position, float),
                                 velocity=np.asarray(velocity, float), effort=np.zeros(0)))
        if tick is None:
            return
        for command in tick.grapple:
            grapple_out.put(GrappleCommand(header=codec.header(now, frames.BASE), command=command))
        for phase in tick.phases:
            status(request, phase, "running")
        if tick.failure:
            status(request, executor.phase, "failed", tick.failure)
        elif tick.done:
            status(request, "done", "done")

    svc.subscribe("joint_states", on_joint_states)
    svc.subscribe("motion_request", on_request)
    svc.subscribe("crane_faults", on_fault)

    def on_bridge_liveliness(sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:   # a bridge that died clears nothing itself
            with lock:
                holds.clear()

    svc.session.liveliness().declare_subscriber(keys.lookup("alive").format(service="can_bridge"),
                                                on_bridge_liveliness)
    svc.thread(planning_worker, name="planning")
    svc.every(1.0 / s.control_rate_hz, control_tick, name="control")
    svc.run()
