"""The one table of the stack's processes: what runs, from which module, in which profile, how it is
restarted and what it needs. With the key table (schemas/keys.py: who publishes and subscribes each
key) it is the dataflow graph.

- `python -m runtime.launcher` starts these processes, in this order (profiles as below).
- `compose.yaml` has one service per process with the same module, profile, restart policy, router
  user and secret, and `config/router/make-secrets.sh` one password per router user;
  tests/test_dataflow.py fails where they drift from this table.
- `config/router/router.json5` is written from both tables (`python -m schemas.acl --write`): a
  process may put exactly the keys the key table names it a publisher of.
- The coordinator waits for its `needs` before it starts the first cycle by itself.

Profiles: () is always started; "sim" only with the simulated plant; "view" only for a live view;
"ros2" only for ROS 2 users (rmw_zenoh topics).
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass

from . import keys

CONFIG = "config/sim.toml"   # the deployment file compose and the launcher pass to every process
ROUTER = "zenoh-router"       # compose's router service: not a process of ours (eclipse/zenoh)


@dataclass(frozen=True)
class Process:
    name: str                          # service name: Service(name), router user, compose service
    module: str                        # python -m <module>
    profiles: tuple[str, ...] = ()     # () = always; ("sim",) = only with --profile sim
    restart: str = "unless-stopped"    # compose restart policy; the launcher follows it too
    needs: tuple[str, ...] = ()        # processes that must be live before it works (see below)
    needs_when: tuple[tuple[str, str], ...] = ()   # (process, the setting that makes it needed)
    doc: str = ""

    @property
    def command(self) -> list[str]:
        return ["python", "-m", self.module, "--config", CONFIG]


# In start order: a process comes after what it needs.
PROCESSES: dict[str, Process] = {p.name: p for p in (
    Process("plant", "sim.plant", profiles=("sim",),
            doc="the pybullet crane, logs and cameras, standing in for the hardware"),
    Process("can_bridge", "services.can_bridge",
            doc="setpoints to CANopen and encoders back as joint states; the safety layer"),
    Process("perception", "services.perception",
            doc="RGB-D frames and joint states to logs in the base frame"),
    Process("clustering", "services.clustering",
            doc="logs (or the yard map's) to piles and the target pile"),
    Process("rendering", "services.rendering",
            doc="the target pile to virtual depth images"),
    Process("grasp", "services.grasp",
            doc="virtual depth to the best grasp"),
    Process("trajectory", "services.trajectory",
            doc="motion requests to planned trajectories and streamed setpoints"),
    Process("counting", "services.counting",
            doc="the grapple view to the tong opening and logs held"),
    Process("coordinator", "services.coordinator",
            needs=("trajectory", "can_bridge", "perception", "clustering", "rendering", "grasp"),
            needs_when=(("counting", "[coordinator] verify_source = 'grapple_state' (the default)"),),
            doc="the loading cycle: map, pick, grasp, unload; the inventory"),
    Process("recorder", "services.recorder",
            doc="every recorded key to MCAP (one subscriber on loader/**)"),
    Process("viz", "services.viz", profiles=("view",),
            doc="joint states to tf, the pipeline's logs, piles and grasp to markers (Foxglove's 3D panel)"),
    Process("foxglove_bridge", "services.foxglove_bridge", profiles=("view",),
            doc="the recorded keys to Foxglove over WebSocket (one subscriber on loader/**)"),
    Process("ros2_bridge", "services.ros2_bridge", profiles=("ros2",),
            doc="the recorded keys as rmw_zenoh topics; cycle control and the e-stop back from ROS 2"),
)}

# Router users that are not processes of the stack (see schemas/keys.py): they may put what the
# key table names them a publisher of. The harness runs beside a local stack, not through the router.
# "ros2": a ROS 2 node over rmw_zenoh; it puts ROS 2 topics only, which the ROS 2 bridge takes in.
ROS2_USER = "ros2"
EXTERNAL_USERS = (keys.OPERATOR, ROS2_USER)


def lookup(name: str) -> Process:
    try:
        return PROCESSES[name]
    except KeyError:
        raise KeyError(f"process {name!r} is not in the process table (schemas/processes.py)") from None


def wanted(profiles: list[str] | tuple[str, ...] = ()) -> list[Process]:
    """The processes a run with these profiles starts, in start order."""
    return [p for p in PROCESSES.values() if not p.profiles or set(p.profiles) & set(profiles)]


def router_users() -> list[str]:
    """Every router user: one per process, then the external ones (config/router/make-secrets.sh)."""
    return list(PROCESSES) + list(EXTERNAL_USERS)


def _names(names: tuple[str, ...]) -> set[str]:
    return set(PROCESSES) if keys.EVERY in names else set(names)


def publishes(name: str, kinds: tuple[str, ...] = ("topic",)) -> list[keys.Key]:
    """The keys a process (or an external user) publishes, "*" expanded."""
    return [k for k in keys.KEYS.values() if k.kind in kinds and name in _names(k.publishers)]


def subscribes(name: str, kinds: tuple[str, ...] = ("topic",)) -> list[keys.Key]:
    """The keys a process (or an external user) subscribes to, "*" expanded."""
    return [k for k in keys.KEYS.values() if k.kind in kinds and name in _names(k.subscribers)]


def upstream(name: str) -> list[str]:
    """The processes whose topics this one subscribes to by name (itself, external users and the
    sim clock that every process follows left out)."""
    found = {p for k in subscribes(name) if name in k.subscribers for p in _names(k.publishers)}
    return [p for p in PROCESSES if p in found and p != name]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m schemas.processes", description=__doc__.splitlines()[0])
    ap.add_argument("--users", action="store_true", help="print the router users, one a line")
    args = ap.parse_args(argv)
    if args.users:
        print("\n".join(router_users()))
        return
    for p in PROCESSES.values():
        needs = list(p.needs) + [f"{n} if {why}" for n, why in p.needs_when]
        print(f"{p.name:<16} {p.module:<26} profiles={','.join(p.profiles) or 'always':<7} "
              f"restart={p.restart}  needs={', '.join(needs) or '-'}  inputs from={', '.join(upstream(p.name)) or '-'}")


if __name__ == "__main__":
    main()
