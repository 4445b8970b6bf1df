"""Camera rendering in a process of its own, for the plant service.

pybullet holds the GIL while it renders (60 ms for a 640x360 frame on an idle core, several
hundred under load); in the physics process that would stall the simulated CAN devices' threads
and the bridge would see lost heartbeats. So the service hands a snapshot of the world (joint
angles, log poses, which logs are held) to this worker, which mirrors it in its own pybullet
client, renders both cameras and publishes them on Zenoh itself.
"""
from __future__ import annotations

import dataclasses
import multiprocessing as mp

from runtime.session import open_session
from schemas import codec, keys

from . import messages
from .settings import CameraSettings, PlantSettings


@dataclasses.dataclass
class Snapshot:
    time: float
    joints: dict            # every joint of the crane, passive ones and tongs included
    logs: dict              # log id -> (position, quaternion xyzw)
    held_ids: list
    crane: bool             # render the crane camera this time
    grapple: bool           # render the grapple view this time
    scene: object = None    # a new Scene after a reset, else None
    seed: int = 0           # the seed of that scene (log colours)


class RenderWorker:
    """Parent side: submit snapshots; at most one frame is in flight."""

    def __init__(self, cameras: CameraSettings, zenoh_settings, scene, seed: int):
        context = mp.get_context("spawn")
        self._conn, child = context.Pipe()
        self._proc = context.Process(target=_serve, args=(child, cameras, zenoh_settings, scene,
                                                          seed),
                                     name="plant-render", daemon=True)
        self._proc.start()
        self._busy = False
        self.dropped = 0
        if self._conn.recv() != "ready":
            raise RuntimeError("plant render worker failed to start")

    def busy(self) -> bool:
        if self._busy and self._conn.poll():
            self._conn.recv()
            self._busy = False
        return self._busy

    def submit(self, snapshot: Snapshot, wait: bool) -> bool:
        """Send a snapshot; with wait=False a busy worker drops it (a real camera drops frames
        too), with wait=True the caller waits for the previous frame first (lock-step)."""
        if wait:
            self.wait()
        elif self.busy():
            self.dropped += 1
            return False
        self._conn.send(snapshot)
        self._busy = True
        return True

    def wait(self) -> None:
        if self._busy:
            self._conn.recv()
            self._busy = False

    def close(self) -> None:
        if self._proc.is_alive():
            try:
                self.wait()
                self._conn.send(None)
            except (BrokenPipeError, EOFError, OSError):
                pass
            self._proc.join(timeout=10)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=5)


def _serve(conn, cameras: CameraSettings, zenoh_settings, scene, seed: int) -> None:
    from .plant import Plant   # imported here: the spawn child builds its own pybullet world
    plant = Plant(PlantSettings(settle_s=0.0, seed=seed), cameras, scene)
    session = open_session(zenoh_settings)
    exprs = {name: keys.lookup(name).expr for name in (
        "crane_camera", "grapple_camera", "sim_truth_segmentation",
        "sim_truth_grapple_segmentation")}

    def put(name, msg):
        session.put(exprs[name], bytes(codec.encode(msg)))

    conn.send("ready")
    try:
        while True:
            try:
                snapshot = conn.recv()
            except EOFError:
                break
            if snapshot is None:
                break
            if snapshot.scene is not None:
                plant.seed = snapshot.seed
                plant.load_logs(snapshot.scene)
            plant.apply_snapshot(snapshot.time, snapshot.joints, snapshot.logs)
            if snapshot.crane:
                frame = plant.render_crane_camera()
                put("crane_camera", messages.rgbd_message(frame))
                put("sim_truth_segmentation", messages.segmentation_message(frame, "32SC1"))
            if snapshot.grapple:
                view = plant.render_grapple_camera(snapshot.held_ids)
                if view is not None:
                    put("grapple_camera", messages.rgbd_message(view))
                    put("sim_truth_grapple_segmentation",
                        messages.segmentation_message(view, "mono8"))
            conn.send("done")
    finally:
        session.close()
        plant.close()
