"""The plant service's step object (no Zenoh): the physics loop's one step (commands, setpoints in
from the CAN devices or directly, physics, truth and clock out, camera snapshots to the render
worker) and its pacing to --speed. The shell (service.py) wires keys and the thread to it."""
from __future__ import annotations

import json
import queue
import threading
import time
from typing import Callable

from crane.description import ACTUATED_JOINTS as ACTUATED
from runtime import MalformedMessage
from schemas.grapple import CLOSE, HOLD, OPEN
from sim.scenes import Scene, SceneError, load_scene, scene_from_dict

from . import messages
from .plant import Plant
from .ramp import SetpointFilter
from .render_worker import Snapshot
from .settings import CameraSettings, PlantSettings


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


class PlantLoop:
    """One thread owns the Plant (pybullet is not thread-safe); the handlers only queue for it.
    `put(key, msg)` publishes; `submit(snapshot, wait)` hands the render worker a snapshot (True
    when taken); `devices` are the simulated CANopen devices, None with --direct."""

    def __init__(self, plant: Plant, settings: PlantSettings, cameras: CameraSettings, devices,
                 put: Callable[[str, object], None], submit: Callable[[Snapshot, bool], bool], log):
        self.plant, self.settings, self.devices = plant, settings, devices
        self.put, self.submit, self.log = put, submit, log
        self.rates = {"clock": Rate(settings.clock_hz), "truth": Rate(settings.truth_hz),
                      "joints": Rate(settings.joints_truth_hz), "can": Rate(settings.can_update_hz),
                      "crane": Rate(cameras.crane_rate_hz), "grapple": Rate(cameras.grapple_rate_hz)}
        self.commands: queue.Queue = queue.Queue()
        self.direct: dict = {}
        self.paused = False
        self.ramp = SetpointFilter()
        self.last_targets = self.last_grapple = None
        self.new_scene_for_renderer = None
        self.wall_start, self.sim_start = time.monotonic(), plant.time

    # --- handlers (any thread)
    def on_command(self, msg) -> None:
        if msg.command == "reset":
            try:
                self.commands.put(("reset", parse_scene(msg.scene, msg.seed) if msg.scene else None, msg.seed))
            except SceneError as exc:
                raise MalformedMessage(str(exc)) from None
        elif msg.command in ("pause", "resume"):
            self.commands.put((msg.command, None, None))
        else:
            raise MalformedMessage(f"sim_command: unknown command {msg.command!r} (reset, pause, resume)")

    def on_setpoints(self, msg) -> None:
        unknown = [n for n in msg.name if n not in ACTUATED]
        if unknown or len(msg.position) != len(msg.name):
            raise MalformedMessage(f"joint_setpoints: bad names {unknown} or lengths")
        self.direct["targets"] = dict(zip(msg.name, map(float, msg.position)))

    def on_grapple(self, msg) -> None:
        # refused here: the physics thread's set_grapple raises on it, and that ended the thread
        if msg.command not in (OPEN, CLOSE, HOLD):
            raise MalformedMessage(f"grapple_command: {msg.command} is not OPEN({OPEN}), CLOSE({CLOSE}) or HOLD({HOLD})")
        self.direct["grapple"] = int(msg.command)

    # --- the physics thread
    def step(self) -> float:
        """One physics step with what it publishes; the wall time (s) to wait before the next."""
        plant = self.plant
        while not self.commands.empty():
            command, new_scene, seed = self.commands.get()
            if command == "reset":
                plant.reset(new_scene if new_scene is not None else plant.scene, seed)
                self.last_targets = self.last_grapple = None
                self.ramp.reset()
                self.new_scene_for_renderer = plant.scene
                self.log.info("reset", extra={"scene": plant.scene.name if plant.scene else None})
            self.paused = command == "pause" or (self.paused and command == "reset")
            self.wall_start, self.sim_start = time.monotonic(), plant.time
        if self.paused:
            return 0.02
        if self.devices is not None:
            targets, grapple = self.devices.setpoints(), self.devices.grapple_command()
        else:
            targets, grapple = self.direct.get("targets"), self.direct.get("grapple")
        if targets and targets != self.last_targets:
            self.ramp.update({k: v for k, v in targets.items() if k in ACTUATED}, plant.time)
            self.last_targets = targets
        if self.last_targets:
            plant.set_joint_targets(*self.ramp.sample(plant.time))
        if grapple is not None and grapple != self.last_grapple:
            plant.set_grapple(grapple)
            self.last_grapple = grapple
        plant.step()
        self.publish()
        crane_due, grapple_due = self.rates["crane"].due(plant.time), self.rates["grapple"].due(plant.time)
        if crane_due or grapple_due or self.new_scene_for_renderer is not None:
            joints, logs = plant.world_state()
            snapshot = Snapshot(plant.time, joints, logs, plant.grapple_truth().held_ids, crane_due, grapple_due,
                                self.new_scene_for_renderer, plant.seed)
            if self.submit(snapshot, self.settings.speed == 0 or self.new_scene_for_renderer is not None):
                self.new_scene_for_renderer = None
        if self.settings.speed > 0:
            return max(0.0, (plant.time - self.sim_start) / self.settings.speed - (time.monotonic() - self.wall_start))
        return 0.0

    def publish(self) -> None:
        plant, rates = self.plant, self.rates
        t = plant.time
        if self.devices is not None and rates["can"].due(t):
            self.devices.update_positions(plant.encoder_joints(), plant.joint_velocities(ACTUATED))
        if rates["clock"].due(t):
            self.put("sim_clock", messages.clock_message(t))
        if rates["joints"].due(t):
            self.put("sim_truth_joints", messages.joints_message(plant.joint_positions(), plant.joint_velocities(), t))
        if rates["truth"].due(t):
            self.put("sim_truth_logs", messages.logs_message(plant.logs(), t))
            self.put("sim_truth_grapple", messages.grapple_message(plant.grapple_truth(), t))

    def run(self, stopping: threading.Event) -> None:
        while not stopping.is_set():
            wait = self.step()
            if wait > 0:
                stopping.wait(wait)
