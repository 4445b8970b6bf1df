"""The plant service: python -m sim.plant [--speed S] [--seed N] [--scene SCENE] [--direct]

Steps the Plant on one thread (pybullet is not thread-safe) and wires it to the world:
- joints go out through the simulated CANopen devices (sim/can_devices.py) and setpoints and the
  grapple command come back from them, as on the real crane; the CAN bridge publishes
  joint_states, the plant never does. With --direct there is no CAN: the plant follows
  joint_setpoints and grapple_command from Zenoh itself (for running without the bridge).
- cameras (crane_camera, grapple_camera), truth (sim_truth_*), and sim_clock, at their rates in
  simulated time; sim_command resets to a scene, pauses, resumes.
"""
from __future__ import annotations

import dataclasses
import json
import queue
import time

from crane.description import ACTUATED_JOINTS as ACTUATED
from runtime import MalformedMessage, Service
from canbus import CanBusSettings
from sim.scenes import Scene, SceneError, load_scene, scene_from_dict

from . import messages
from .plant import GRAPPLE_CLOSE, GRAPPLE_HOLD, GRAPPLE_OPEN, Plant
from .ramp import SetpointFilter
from .render_worker import RenderWorker, Snapshot
from .settings import CameraSettings, PlantSettings


def add_arguments(parser) -> None:
    parser.add_argument("--speed", type=float, help="1.0 real time, 0 = as fast as possible")
    parser.add_argument("--seed", type=int, help="seed for scene randomisation")
    parser.add_argument("--scene", help="scene file, scene name, Table 4.3 config or random:<seed>")
    parser.add_argument("--direct", action="store_true", default=None,
                        help="no CAN: follow joint_setpoints/grapple_command from Zenoh directly")


def effective_settings(settings: PlantSettings, args) -> PlantSettings:
    """The [plant] settings with the command line's overrides."""
    overrides = {name: getattr(args, name) for name in ("speed", "seed", "scene", "direct")
                 if getattr(args, name, None) is not None}
    if overrides.get("speed", 0.0) < 0:
        raise SystemExit("plant: --speed must be >= 0")
    return dataclasses.replace(settings, **overrides)


def parse_scene(text: str, seed: int) -> Scene:
    """A SimCommand's scene: JSON in the sim/scenes format, or a scene name."""
    if text.lstrip().startswith("{"):
        try:
            return scene_from_dict(json.loads(text), "sim_command.scene")
        except json.JSONDecodeError as exc:
            raise SceneError(f"sim_command.scene: not valid JSON: {exc}") from None
    return load_scene(text, seed)


class Rate:
    """Due times at a fixed rate in simulated time (0 Hz: never)."""

    def __init__(self, hz: float):
        self.period = 1.0 / hz if hz > 0 else None
        self.next = 0.0

    def due(self, t: float) -> bool:
        if self.period is None or t + 1e-9 < self.next:
            return False
        self.next = max(self.next + self.period, t)
        return True


def main(argv=None) -> None:
    svc = Service("plant", PlantSettings, argv, add_arguments=add_arguments)
    settings = effective_settings(svc.settings, svc.args)
    cameras = svc.section("cameras", CameraSettings)
    try:
        scene = load_scene(settings.scene, settings.seed)
    except SceneError as exc:
        svc.log.error("refusing to start: bad scene", extra={"error": str(exc)})
        svc.close()
        raise SystemExit(2) from None
    plant = Plant(settings, cameras, scene)
    renderer = RenderWorker(cameras, svc.zenoh_settings, plant.scene, plant.seed)
    devices = None
    if not settings.direct:
        from sim.can_devices import SimulatedCraneDevices
        devices = SimulatedCraneDevices(svc.section("can_bridge.bus", CanBusSettings))

    pub = {name: svc.publisher(name) for name in (
        "sim_clock", "sim_truth_logs", "sim_truth_grapple", "sim_truth_joints")}
    commands: queue.Queue = queue.Queue()
    direct_setpoints: dict = {}

    def on_command(msg) -> None:
        if msg.command == "reset":
            try:
                commands.put(("reset", parse_scene(msg.scene, msg.seed) if msg.scene else None,
                              msg.seed))
            except SceneError as exc:
                raise MalformedMessage(str(exc)) from None
        elif msg.command in ("pause", "resume"):
            commands.put((msg.command, None, None))
        else:
            raise MalformedMessage(f"sim_command: unknown command {msg.command!r} "
                                   f"(reset, pause, resume)")

    svc.subscribe("sim_command", on_command)
    if settings.direct:
        def on_setpoints(msg) -> None:
            unknown = [n for n in msg.name if n not in ACTUATED]
            if unknown or len(msg.position) != len(msg.name):
                raise MalformedMessage(f"joint_setpoints: bad names {unknown} or lengths")
            direct_setpoints["targets"] = dict(zip(msg.name, map(float, msg.position)))

        def on_grapple(msg) -> None:
            # refused here: the physics thread's set_grapple raises on it, and that ended the thread
            if msg.command not in (GRAPPLE_OPEN, GRAPPLE_CLOSE, GRAPPLE_HOLD):
                raise MalformedMessage(f"grapple_command: {msg.command} is not OPEN(0), CLOSE(1) "
                                       f"or HOLD(2)")
            direct_setpoints["grapple"] = int(msg.command)
        svc.subscribe("joint_setpoints", on_setpoints, latest=True)
        svc.subscribe("grapple_command", on_grapple)

    def loop() -> None:
        rates = {"clock": Rate(settings.clock_hz), "truth": Rate(settings.truth_hz),
                 "joints": Rate(settings.joints_truth_hz), "can": Rate(settings.can_update_hz),
                 "crane": Rate(cameras.crane_rate_hz), "grapple": Rate(cameras.grapple_rate_hz)}
        paused = False
        wall_start, sim_start = time.monotonic(), plant.time
        last_targets, last_grapple = None, None
        ramp = SetpointFilter()
        new_scene_for_renderer = None
        while not svc.stopping.is_set():
            while not commands.empty():
                command, new_scene, seed = commands.get()
                if command == "reset":
                    plant.reset(new_scene if new_scene is not None else plant.scene, seed)
                    last_targets, last_grapple = None, None
                    ramp.reset()
                    new_scene_for_renderer = plant.scene
                    svc.log.info("reset", extra={"scene": plant.scene.name if plant.scene else None})
                paused = command == "pause" or (paused and command == "reset")
                wall_start, sim_start = time.monotonic(), plant.time
            if paused:
                svc.stopping.wait(0.02)
                continue
            if devices is not None:
                targets, grapple = devices.setpoints(), devices.grapple_command()
            else:
                targets, grapple = direct_setpoints.get("targets"), direct_setpoints.get("grapple")
            if targets and targets != last_targets:
                ramp.update({k: v for k, v in targets.items() if k in ACTUATED}, plant.time)
                last_targets = targets
            if last_targets:
                plant.set_joint_targets(*ramp.sample(plant.time))
            if grapple is not None and grapple != last_grapple:
                plant.set_grapple(grapple)
                last_grapple = grapple
            plant.step()
            publish(plant, rates, devices, pub)
            crane_due, grapple_due = rates["crane"].due(plant.time), rates["grapple"].due(plant.time)
            if crane_due or grapple_due or new_scene_for_renderer is not None:
                joints, logs = plant.world_state()
                sent = renderer.submit(Snapshot(
                    plant.time, joints, logs, plant.grapple_truth().held_ids, crane_due,
                    grapple_due, new_scene_for_renderer, plant.seed), wait=settings.speed == 0
                    or new_scene_for_renderer is not None)
                if sent:
                    new_scene_for_renderer = None
            if settings.speed > 0:
                ahead = (plant.time - sim_start) / settings.speed - (time.monotonic() - wall_start)
                if ahead > 0:
                    svc.stopping.wait(ahead)

    svc.thread(loop, name="physics")
    try:
        svc.run()
    finally:
        if devices is not None:
            devices.close()
        svc.log.info("render worker", extra={"dropped_frames": renderer.dropped})
        renderer.close()
        plant.close()


def publish(plant: Plant, rates: dict, devices, pub: dict) -> None:
    t = plant.time
    if devices is not None and rates["can"].due(t):
        devices.update_positions(plant.encoder_joints(), plant.joint_velocities(ACTUATED))
    if rates["clock"].due(t):
        pub["sim_clock"].put(messages.clock_message(t))
    if rates["joints"].due(t):
        pub["sim_truth_joints"].put(messages.joints_message(plant.joint_positions(),
                                                            plant.joint_velocities(), t))
    if rates["truth"].due(t):
        pub["sim_truth_logs"].put(messages.logs_message(plant.logs(), t))
        pub["sim_truth_grapple"].put(messages.grapple_message(plant.grapple_truth(), t))
