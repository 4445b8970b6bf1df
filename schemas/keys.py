"""The one table of every Zenoh key, in the style of openpilot's cereal/services.py.

Each row: the key expression, its message type, its nominal rate (Hz, 0 = on event), whether the
recorder writes it to MCAP, its kind (a published topic, a queryable, or a liveliness token), and
the dataflow graph: who publishes it and who subscribes to it, by process name.
Publishing, subscribing or querying a key that is not here is an error (see `lookup`).
`{service}` in a key is filled with a service's name.

The names in `publishers` and `subscribers` are the processes of `schemas/processes.py`, and:
- "*": every process of that table (every one is a `runtime.Service`: each declares its health
  queryable and liveliness token, and follows `sim_clock` when `[clock] source = "sim"`);
- "operator": a person at the crane, or a tool on their behalf (router user "operator");
- "harness": the evaluation harnesses and tests that run beside a stack in simulation
  (sim/eval_*.py, sim/main_job.py, tests/); listed only for what they need the stack for.
The recorder, the Foxglove bridge and the ROS 2 bridge subscribe to loader/** (one wildcard subscriber
each) and keep the recorded keys: the table adds them to the subscribers of every recorded topic
(WILDCARD). The ROS 2 bridge also puts what ROS 2 nodes send on the keys it is named a publisher of.
`when` names the setting that chooses a conditional publisher or subscriber; anything not in it
publishes or subscribes always. For a queryable, the publishers answer and the subscribers ask; for a
liveliness token, the publishers declare it and the subscribers watch it.
`python -m schemas.graph` prints the graph and draws it (docs/dataflow.png);
tests/test_dataflow.py checks it against the services' code, compose.yaml and the router ACL.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

Kind = Literal["topic", "queryable", "liveliness"]


@dataclass(frozen=True)
class Key:
    name: str
    expr: str
    msgtype: str
    rate_hz: float
    recorded: bool
    kind: Kind = "topic"
    doc: str = ""
    publishers: tuple[str, ...] = ()
    subscribers: tuple[str, ...] = ()
    when: tuple[tuple[str, str], ...] = ()   # (process, the setting that chooses it)

    def format(self, **fields: str) -> str:
        return self.expr.format(**fields)

    def condition(self, process: str) -> str | None:
        """The setting under which `process` publishes or subscribes this key (None: always)."""
        return dict(self.when).get(process)


class UnknownKeyError(KeyError):
    pass


EVERY = "*"
OPERATOR = "operator"
HARNESS = "harness"
# the processes with one subscriber on loader/** that keep the recorded keys (MCAP, Foxglove, ROS 2)
WILDCARD = ("recorder", "foxglove_bridge", "ros2_bridge")


def _table(*rows: tuple) -> dict[str, Key]:
    table = {}
    for row in rows:
        fields, flow = row[:7], row[7:]
        publishers, subscribers, when = tuple(flow) + ((), (), {})[len(flow):]
        subscribers = tuple(subscribers)
        if fields[4] and fields[5] == "topic":
            subscribers += tuple(w for w in WILDCARD if w not in subscribers)
        key = Key(*fields, publishers=tuple(publishers), subscribers=subscribers,
                  when=tuple(sorted(dict(when).items())))
        if key.name in table:
            raise ValueError(f"key table: duplicate name {key.name!r}")
        for process in dict(when):
            if process not in key.publishers + key.subscribers:
                raise ValueError(f"key table: {key.name}: when names {process!r}, which neither "
                                 f"publishes nor subscribes it")
        table[key.name] = key
    return table


# name, key expression, message type, rate Hz, recorded, kind, what it carries,
# publishers, subscribers, {process: the setting that chooses it}
# by default the plant's simulated CAN devices take what the bridge sends; direct: no CAN
DIRECT = {"plant": "[plant] direct = true"}
SIM_CLOCK = {EVERY: "[clock] source = 'sim' (config/sim.toml; the default 'wall' follows none)"}
KEYS: dict[str, Key] = _table(
    # --- simulation only (the plant stands in for the hardware); never read by the pipeline
    ("sim_clock", "loader/sim/clock", "rosgraph_msgs/msg/Clock", 100, True, "topic",
     "the plant's simulated time; services follow it when clock.source = 'sim'",
     ("plant",), (EVERY, HARNESS), SIM_CLOCK),
    ("sim_command", "loader/sim/command", "loader_msgs/msg/SimCommand", 0, True, "topic",
     "reset the plant to a scene, pause, resume (evaluation, datasets)",
     (HARNESS,), ("plant",)),
    ("sim_truth_logs", "loader/sim/truth/logs", "loader_msgs/msg/LogArray", 5, True, "topic",
     "true log poses, lengths and diameters",
     ("plant",), (HARNESS,)),
    ("sim_truth_segmentation", "loader/sim/truth/segmentation", "sensor_msgs/msg/Image", 5, False,
     "topic", "per-pixel object id of the crane camera frame (32SC1, -1 background)",
     ("plant",), ()),
    ("sim_truth_grapple_segmentation", "loader/sim/truth/grapple_segmentation",
     "sensor_msgs/msg/Image", 5, False, "topic",
     "per-pixel class of the grapple view (0 background, 1 grapple, 2 grasped log)",
     ("plant",), (HARNESS,)),
    ("sim_truth_grapple", "loader/sim/truth/grapple", "loader_msgs/msg/GrappleState", 5, True,
     "topic", "true tong opening and number of logs held",
     ("plant",), (HARNESS,)),
    ("sim_truth_joints", "loader/sim/truth/joints", "sensor_msgs/msg/JointState", 50, True, "topic",
     "every joint of the simulated crane, passive ones included",
     ("plant",), (HARNESS,)),
    # --- cameras
    ("crane_camera", "loader/camera/crane/rgbd", "loader_msgs/msg/RgbdFrame", 5, True, "topic",
     "the crane-mounted ZED 2i RGB-D frame",
     ("plant",), ("perception",)),
    ("grapple_camera", "loader/camera/grapple/rgbd", "loader_msgs/msg/RgbdFrame", 5, True, "topic",
     "the crane camera's view of the grapple for counting",
     ("plant",), ("counting", HARNESS)),
    # --- crane actuation (CAN bridge)
    ("joint_states", "loader/crane/joint_states", "sensor_msgs/msg/JointState", 100, True, "topic",
     "encoder positions and velocities of the actuated joints",
     ("can_bridge",), ("perception", "trajectory", "coordinator", "viz")),
    ("joint_setpoints", "loader/crane/setpoints", "sensor_msgs/msg/JointState", 100, True, "topic",
     "joint position/velocity setpoints; only the trajectory service may put them",
     ("trajectory",), ("can_bridge", "plant"), DIRECT),
    ("grapple_command", "loader/crane/grapple_command", "loader_msgs/msg/GrappleCommand", 0, True,
     "topic", "open/close the tongs; only the trajectory service may put it",
     ("trajectory",), ("can_bridge", "plant"), DIRECT),
    ("crane_faults", "loader/crane/faults", "loader_msgs/msg/Fault", 0, True, "topic",
     "safety faults: stale setpoints, clamps, heartbeat loss, e-stop",
     ("can_bridge",), ("trajectory", HARNESS)),
    ("estop", "loader/crane/estop", "loader_msgs/msg/EStop", 0, True, "topic",
     "engage or reset the emergency stop",
     (OPERATOR, "ros2_bridge"), ("can_bridge",)),
    # --- perception and planning
    ("logs", "loader/perception/logs", "loader_msgs/msg/LogArray", 5, True, "topic",
     "logs found in the crane camera frame, in the base frame",
     ("perception",), ("clustering", "coordinator", "viz"),
     {"clustering": "[clustering] source = 'logs' (the default)"}),
    ("clusters", "loader/clustering/clusters", "loader_msgs/msg/LogClusters", 5, True, "topic",
     "all piles and the index of the target",
     ("clustering",), ("coordinator", "viz")),
    ("yard_map", "loader/coordinator/yard_map", "loader_msgs/msg/YardMap", 0, True, "topic",
     "logs fused over views into one map of the yard (to load, left with reasons, sectors seen)",
     ("coordinator",), ("clustering", "viz", HARNESS),
     {"clustering": "[clustering] source = 'yard_map' (config/sim.toml)"}),
    ("target_cluster", "loader/clustering/target", "loader_msgs/msg/LogCluster", 5, True, "topic",
     "the pile to load next",
     ("clustering",), ("rendering",),
     {"rendering": "[rendering] render_on_target = true (the default)"}),
    ("render_request", "loader/rendering/request", "loader_msgs/msg/RenderRequest", 0, True,
     "topic", "render this pile now",
     ("coordinator",), ("rendering", HARNESS)),
    ("virtual_depth", "loader/rendering/depth", "loader_msgs/msg/VirtualDepth", 0, True, "topic",
     "300x300 virtual depth image of the target pile with intrinsics and pose",
     ("rendering",), ("grasp", "coordinator")),
    ("grasp", "loader/grasp/grasp", "loader_msgs/msg/Grasp", 0, True, "topic",
     "best grasp in the base frame",
     ("grasp",), ("coordinator", "viz", HARNESS)),
    ("grasp_quality", "loader/grasp/quality", "sensor_msgs/msg/Image", 0, True, "topic",
     "grasp quality map for viewing (mono8)",
     ("grasp",), ()),
    ("grapple_state", "loader/counting/grapple_state", "loader_msgs/msg/GrappleState", 5, True,
     "topic", "estimated tong opening and logs held",
     ("counting",), ("coordinator",)),
    # --- motion
    ("motion_request", "loader/trajectory/request", "loader_msgs/msg/MotionRequest", 0, True,
     "topic", "execute a grasp, unload, home, stop",
     ("coordinator",), ("trajectory", HARNESS)),
    ("motion_status", "loader/trajectory/status", "loader_msgs/msg/MotionStatus", 0, True, "topic",
     "phase and outcome of the motion in progress",
     ("trajectory",), ("coordinator", HARNESS)),
    ("planned_trajectory", "loader/trajectory/plan", "trajectory_msgs/msg/JointTrajectory", 0,
     True, "topic", "the time-parameterised joint trajectory about to be streamed",
     ("trajectory",), ()),
    # --- the loading cycle
    ("cycle_command", "loader/cycle/command", "loader_msgs/msg/CycleCommand", 0, True, "topic",
     "start/stop a cycle; only the cycle coordinator may put it",
     ("coordinator",), ()),
    ("cycle_control", "loader/cycle/control", "loader_msgs/msg/CycleCommand", 0, True, "topic",
     "operator or evaluation harness to the cycle coordinator: start | stop | pause | resume",
     (OPERATOR, HARNESS, "ros2_bridge"), ("coordinator",)),
    ("cycle_events", "loader/cycle/events", "loader_msgs/msg/CycleEvent", 0, True, "topic",
     "every state transition and abort, with its reason",
     ("coordinator",), (HARNESS,)),
    ("inventory", "loader/cycle/inventory", "loader_msgs/msg/Inventory", 0, True, "topic",
     "logs loaded so far",
     ("coordinator",), (HARNESS,)),
    # --- viewing
    ("markers", "loader/viz/markers", "visualization_msgs/msg/MarkerArray", 5, True, "topic",
     "the crane's and bunk's boxes, logs seen and mapped, piles and the grasp, for Foxglove's 3D panel",
     ("viz",), ()),
    ("tf", "loader/viz/tf", "tf2_msgs/msg/TFMessage", 10, True, "topic",
     "crane link transforms from encoder forward kinematics",
     ("viz",), ()),
    # --- every service
    ("health", "loader/health/{service}", "loader_msgs/msg/ServiceHealth", 0, False, "queryable",
     "a service's counters, answered on query",
     (EVERY,), (OPERATOR, HARNESS)),
    ("alive", "loader/alive/{service}", "", 0, False, "liveliness",
     "a service's liveliness token (the trajectory service watches only the CAN bridge's)",
     (EVERY,), ("coordinator", "trajectory", OPERATOR, HARNESS)),
)


def lookup(name: str) -> Key:
    """The table row for a key name; anything not in the table is refused."""
    try:
        return KEYS[name]
    except KeyError:
        raise UnknownKeyError(f"key {name!r} is not in the key table (schemas/keys.py)") from None


def by_expr(expr: str) -> Key:
    """The table row for a concrete key expression (as seen on the wire)."""
    for key in KEYS.values():
        if key.expr == expr:
            return key
    for key in KEYS.values():
        if "{" in key.expr:
            prefix = key.expr.split("{", 1)[0]
            if expr.startswith(prefix) and "/" not in expr[len(prefix):]:
                return key
    raise UnknownKeyError(f"key expression {expr!r} is not in the key table (schemas/keys.py)")


def recorded_keys() -> list[Key]:
    return [k for k in KEYS.values() if k.recorded and k.kind == "topic"]
