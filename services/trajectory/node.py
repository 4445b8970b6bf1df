"""The trajectory service's step object (no Zenoh): measured joints in, the bridge's holds, motion
requests planned and executed, and the setpoint, grapple command and status messages out, each as
(key, message). Thread-safe: the shell calls it from its subscribers, its planning thread and its
control timer."""
from __future__ import annotations

import threading
from typing import Callable

import numpy as np

from crane import description as desc
from runtime import MalformedMessage
from schemas import codec, frames

from .executor import Executor
from .motions import ACTIONS, MotionPlanner, RefusedError, Step
from .settings import Settings
from .timing import joint_trajectory_points

JOINTS = desc.ACTUATED_JOINTS
JointState = codec.msgtype("sensor_msgs/msg/JointState")
MotionStatus = codec.msgtype("loader_msgs/msg/MotionStatus")
GrappleCommand = codec.msgtype("loader_msgs/msg/GrappleCommand")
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



def status_message(request, phase: str, state: str, reason: str, now: float):
    return MotionStatus(header=codec.header(now, frames.BASE), request_id=request.request_id,
                        action=request.action, phase=phase, state=state, reason=reason)


class Trajectory:
    """Plans each motion request from the measured joints and streams it; holds otherwise."""

    def __init__(self, settings: Settings, planner: MotionPlanner | None = None):
        self.settings = settings
        self.planner = planner or MotionPlanner(settings)
        self.lock = threading.Lock()
        self.known: dict[str, float] = {}
        self.holds = BridgeHolds()
        self.measured: np.ndarray | None = None
        self.measured_at = -1.0
        self.hold: np.ndarray | None = None
        self.executor: Executor | None = None
        self.request = None

    # --- inputs
    def on_joint_states(self, msg, now: float) -> None:
        # The CAN bridge may report a subset of the joints (one encoder's PDO): merge by name.
        if len(msg.position) != len(msg.name):
            raise MalformedMessage(f"joint_states has {len(msg.name)} names, {len(msg.position)} positions")
        update = {n: float(v) for n, v in zip(msg.name, msg.position) if n in JOINTS}
        if not all(np.isfinite(v) for v in update.values()):
            raise MalformedMessage("joint_states has non-finite positions")
        with self.lock:
            self.known.update(update)
            if len(self.known) < len(JOINTS):
                return
            q = np.array([self.known[j] for j in JOINTS], float)
            self.measured, self.measured_at = q, now
            if self.hold is None:
                self.hold = q.copy()

    def on_fault(self, msg) -> None:
        with self.lock:
            self.holds.update(msg.code, msg.subject, bool(msg.active))

    def bridge_lost(self) -> None:
        """The bridge's token went: a bridge that died clears nothing itself."""
        with self.lock:
            self.holds.clear()

    def refusal(self, msg, now: float):
        """A status refusing a request no plan can serve (an unknown action), else None."""
        if msg.action not in ACTIONS:
            return status_message(msg, "", "refused", f"unknown action {msg.action!r} ({' | '.join(ACTIONS)})", now)
        return None

    # --- planning (the shell's planning thread)
    def start_joints(self, now: float) -> np.ndarray | None:
        """The measured joints, when fresh enough to start a motion from."""
        with self.lock:
            return self.measured if now - self.measured_at <= JOINT_STATE_MAX_AGE_S else None

    def abort(self, reason: str, now: float) -> list:
        with self.lock:
            executor, request = self.executor, self.request
            self.executor = self.request = None
            if executor is not None:   # hold where the stream is, not where the motion started
                self.hold = executor.setpoint
        if executor is not None and not executor.finished:
            return [("motion_status", status_message(request, executor.phase, "failed", reason, now))]
        return []

    def plan(self, msg, now: Callable[[], float], sleep: Callable[[float], None],
             stopping: Callable[[], bool]) -> list:
        """Serve one request: stop, or plan from fresh measured joints (waiting up to
        joint_states_wait_s for them) and start it. The messages to put, as (key, message)."""
        s = self.settings
        if msg.action == "stop":
            return (self.abort(f"stopped by request {msg.request_id}", now())
                    + [("motion_status", status_message(msg, "done", "done", "", now()))])
        waited_from, start = now(), None
        while start is None and not stopping():
            start = self.start_joints(now())
            if start is None:
                if now() - waited_from > s.joint_states_wait_s:
                    return [("motion_status", status_message(
                        msg, "", "refused", f"no fresh joint_states from the CAN bridge within "
                                            f"{s.joint_states_wait_s:.0f} s", now()))]
                sleep(0.05)
        if start is None:
            return []
        out = self.abort(f"preempted by request {msg.request_id} ({msg.action})", now())
        g = msg.grasp.position
        try:
            steps = self.planner.plan(msg.action, start, (g.x, g.y, g.z), float(msg.grasp.yaw),
                                      float(msg.return_slew))
        except RefusedError as exc:
            return out + [("motion_status", status_message(msg, "", "refused", str(exc), now()))]
        out.append(("planned_trajectory", trajectory_message(steps, now(), 1.0 / s.control_rate_hz)))
        with self.lock:
            self.executor = Executor(steps, now(), start, s.tracking_tolerance, s.tracking_timeout_s,
                                     s.max_advance_s, s.lag_slow, s.lag_stop)
            self.request = msg
            self.hold = start.copy()
        return out

    # --- control (the shell's timer)
    def control(self, now: float) -> tuple[list, str]:
        """One control period: the setpoint (the motion's, or the held position), its grapple
        commands and statuses; and a warning when the crane moved while idle ("" otherwise)."""
        warning = ""
        with self.lock:
            executor, request, measured = self.executor, self.request, self.measured
            if executor is None:
                hold = self.hold
                if hold is None:
                    return [], ""            # nothing measured yet: nothing to hold
                if measured is not None and np.max(np.abs(measured - hold)) > RESYNC_DEVIATION:
                    warning = (f"crane moved while idle: holding the measured position "
                               f"{measured.round(3).tolist()} (was {hold.round(3).tolist()})")
                    hold = self.hold = measured.copy()
                position, velocity, tick = hold, np.zeros(len(JOINTS)), None
            else:
                tick = executor.tick(now, measured, self.holds.reason())
                position, velocity = tick.position, tick.velocity
                self.hold = executor.hold
                if tick.done or tick.failure:
                    self.executor = self.request = None
                    # a failed motion stops where its setpoint is (a stall keeps it mid-path)
                    self.hold = np.asarray(position, float).copy()
        out = [("joint_setpoints", JointState(header=codec.header(now, frames.BASE), name=list(JOINTS),
                                              position=np.asarray(position, float),
                                              velocity=np.asarray(velocity, float), effort=np.zeros(0)))]
        if tick is None:
            return out, warning
        out += [("grapple_command", GrappleCommand(header=codec.header(now, frames.BASE), command=c))
                for c in tick.grapple]
        out += [("motion_status", status_message(request, phase, "running", "", now)) for phase in tick.phases]
        if tick.failure:
            out.append(("motion_status", status_message(request, executor.phase, "failed", tick.failure, now)))
        elif tick.done:
            out.append(("motion_status", status_message(request, "done", "done", "", now)))
        return out, warning
