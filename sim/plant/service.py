"""The plant service: python -m sim.plant [--speed S] [--seed N] [--scene SCENE] [--direct]

Steps the Plant on one thread (pybullet is not thread-safe) and wires it to the world:
- joints go out through the simulated CANopen devices (sim/can_devices.py) and setpoints and the
  grapple command come back from them, as on the real crane; the CAN bridge publishes
  joint_states, the plant never does. With --direct there is no CAN: the plant follows
  joint_setpoints and grapple_command from Zenoh itself (for running without the bridge).
- cameras (crane_camera, grapple_camera), truth (sim_truth_*), and sim_clock, at their rates in
  simulated time; sim_command resets to a scene, pauses, resumes.
The loop's logic is node.py's PlantLoop; this shell wires keys and the thread to it.
"""
from __future__ import annotations

import dataclasses

from canbus import CanBusSettings
from runtime import Service
from sim.scenes import SceneError, load_scene

from .node import PlantLoop
from .plant import Plant
from .render_worker import RenderWorker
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
    outs = {name: svc.publisher(name) for name in
            ("sim_clock", "sim_truth_logs", "sim_truth_grapple", "sim_truth_joints")}
    loop = PlantLoop(plant, settings, cameras, devices, lambda key, msg: outs[key].put(msg),
                     lambda snapshot, wait: renderer.submit(snapshot, wait=wait), svc.log)
    svc.subscribe("sim_command", loop.on_command)
    if settings.direct:
        svc.subscribe("joint_setpoints", loop.on_setpoints, latest=True)
        svc.subscribe("grapple_command", loop.on_grapple)
    svc.thread(lambda: loop.run(svc.stopping), name="physics")
    try:
        svc.run()
    finally:
        if devices is not None:
            devices.close()
        svc.log.info("render worker", extra={"dropped_frames": renderer.dropped})
        renderer.close()
        plant.close()
