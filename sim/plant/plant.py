"""The pybullet plant: the crane, logs, the bunk, and the cameras, stepped in-process.

    plant = Plant(PlantSettings(), CameraSettings(), scene=load_scene("crossed_pair"))
    plant.set_joint_targets({"slew": 0.3, ...})        # PD position control (actuated joints)
    plant.set_grapple(GRAPPLE_CLOSE)                   # tongs closed by force (0 open, 1 close, 2 hold)
    plant.step(240)                                    # physics steps (240 Hz)
    frame = plant.render_crane_camera()                # rgb, depth (m, NaN), segmentation, K, pose
    plant.close()

Nothing here publishes: the service shell (service.py) wires this to Zenoh and CAN, the dataset
generators and tests drive it directly. The camera's pose comes from FK of the encoder joints
(crane.kinematics), the same computation the pipeline makes, never from the simulator.
"""
from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pybullet as p

from cameras import quaternion_from_rotation
from cameras.pinhole import PinholeCamera
from cameras.stereo import StereoModel
from crane import description as desc
from crane.kinematics import CraneModel
from crane.urdf import URDF_PATH, rot_x, rot_y, rot_z
from sim.scenes import Scene
from schemas.grapple import CLOSE as GRAPPLE_CLOSE, HOLD as GRAPPLE_HOLD, OPEN as GRAPPLE_OPEN

from . import camera as cam
from . import textures
from .settings import CameraSettings, PlantSettings

CRANE_ID = 1000        # crane camera segmentation: logs keep their scene id (0..999)
BUNK_ID = 1001
BACKGROUND_ID = -1     # ground and sky
GRAPPLE_CLASS, HELD_LOG_CLASS = 1, 2
# Standing pose: boom up and folded, grapple clear of the working area.
HOME = {"slew": 0.0, "main_boom": 1.1, "outer_boom": -1.6, "telescope": 0.13, "rotator": 0.0}
GROUND_COLOUR = (0.42, 0.42, 0.40, 1.0)
TEXTURE_DIR = Path(tempfile.gettempdir()) / "loader-plant-textures"   # written once, the same each time
GRAPPLE_LINKS = ("grapple_pitch_link", "grapple_roll_link", "rotator_link", "tong_left_link",
                 "tong_right_link")


@dataclass
class CameraFrame:
    rgb: np.ndarray             # (H, W, 3) uint8
    depth: np.ndarray           # (H, W) float32 planar z, m, NaN = no return
    segmentation: np.ndarray    # (H, W) int32: crane camera object ids / grapple view classes
    intrinsics: PinholeCamera
    pose: np.ndarray            # optical frame in the base frame (from encoder FK)
    stamp: float                # sim time, s
    window: tuple[float, float, float] | None = None   # grapple view: crop of the crane frame


@dataclass
class LogState:
    id: int
    length: float
    diameter: float
    position: np.ndarray
    rotation: np.ndarray       # log frame (x along the log) in the base frame
    pile: int | None = None

    @property
    def rpy(self) -> tuple[float, float, float]:
        """eq. 3.2 angles: R = Rz(yaw) Ry(pitch) Rx(roll)."""
        r = self.rotation
        pitch = math.atan2(-r[2, 0], math.hypot(r[0, 0], r[1, 0]))
        return math.atan2(r[2, 1], r[2, 2]), pitch, math.atan2(r[1, 0], r[0, 0])


@dataclass
class GrappleTruth:
    opening_cm: float
    held_ids: list[int] = field(default_factory=list)

    @property
    def count(self) -> int:
        return len(self.held_ids)


# The cylinder shape's axis is z; a log's axis is its x: body = log * Ry(pi/2).
_LOG_TO_BODY = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])


def body_frictions(s: PlantSettings) -> dict[str, float]:
    """Each body's Bullet friction coefficients from the settings' pair values. Bullet takes a
    contact's friction as the product of its bodies' (rolling: rolling_a * friction_b +
    friction_a * rolling_b), so a log gets sqrt(wood on wood) and the others their pair divided
    by that: every log-body product is the pair's value. The tongs' steel on the gravel is a
    pair of its own ("ground_for_tongs": the ground twin the crane touches)."""
    log = math.sqrt(s.log_friction)
    tong = s.tong_friction / log
    tong_ground = (s.tong_friction * s.ground_friction / s.log_friction if s.tong_ground_friction is None
                   else s.tong_ground_friction)
    return {"log": log, "ground": s.ground_friction / log, "tong": tong,
            "bunk": s.bunk_friction / log, "log_rolling": s.rolling_friction / (2.0 * log),
            "ground_for_tongs": tong_ground / tong}


class Plant:
    def __init__(self, settings: PlantSettings | None = None,
                 cameras: CameraSettings | None = None, scene: Scene | None = None,
                 seed: int | None = None):
        self.settings = settings or PlantSettings()
        self.cameras = cameras or CameraSettings()
        self.stereo = StereoModel.preset(self.cameras.preset, self.cameras.noise_scale)
        self.kinematics = CraneModel()
        self.client = p.connect(p.DIRECT)
        self._egl = None
        if self.cameras.renderer == "egl":
            import pkgutil
            egl = pkgutil.get_loader("eglRenderer")
            self._egl = p.loadPlugin(egl.get_filename(), "_eglRendererPlugin",
                                     physicsClientId=self.client)
        self.dt = 1.0 / self.settings.physics_hz
        self.time = 0.0
        self.steps = 0
        self._logs: dict[int, tuple[int, object]] = {}    # body id -> (log id, LogSpec)
        self._targets: dict[str, float] = {}
        self._build_world()
        self.scene: Scene | None = None
        self.reset(scene, self.settings.seed if seed is None else seed)

    # --- world ------------------------------------------------------------------------------
    def _call(self, fn, *args, **kwargs):
        return fn(*args, physicsClientId=self.client, **kwargs)

    def _build_world(self) -> None:
        s = self.settings
        self._call(p.setTimeStep, self.dt)
        self._call(p.setGravity, 0, 0, -9.81)
        self._call(p.setPhysicsEngineParameter, numSolverIterations=s.solver_iterations)
        half = [30.0, 30.0, 0.05]
        ground_shape = self._call(p.createCollisionShape, p.GEOM_BOX, halfExtents=half)
        self._bark = None
        if self.stereo.ideal:
            ground_visual = self._call(p.createVisualShape, p.GEOM_BOX, halfExtents=half,
                                       rgbaColor=GROUND_COLOUR)
        else:   # stereo matches on texture: gravel tiled on the ground (3 mm a texel), bark on logs
            self._bark, gravel = (self._call(p.loadTexture, str(path)) for path in textures.write(TEXTURE_DIR))
            n, top, tiles = half[0], half[2], 20.0
            ground_visual = self._call(
                p.createVisualShape, p.GEOM_MESH, vertices=[[-n, -n, top], [n, -n, top], [n, n, top], [-n, n, top]],
                indices=[0, 1, 2, 0, 2, 3], uvs=[[0, 0], [tiles, 0], [tiles, tiles], [0, tiles]],
                normals=[[0, 0, 1]] * 4, rgbaColor=[1, 1, 1, 1])
        self.ground = self._call(p.createMultiBody, 0, ground_shape, ground_visual, [0, 0, -0.05])
        if not self.stereo.ideal:
            self._call(p.changeVisualShape, self.ground, -1, textureUniqueId=gravel)
        self.frictions = body_frictions(s)
        self._call(p.changeDynamics, self.ground, -1, lateralFriction=self.frictions["ground"])
        self.crane = self._call(p.loadURDF, str(URDF_PATH), useFixedBase=True,
                                flags=p.URDF_USE_INERTIA_FROM_FILE)
        # By the product rule the tongs' steel on the gravel is tong x ground / wood on wood (1.94).
        # To set that pair on its own the crane touches an invisible twin of the ground, which
        # touches nothing else (the logs are kept off it in _add_log).
        unseen = self._call(p.createVisualShape, p.GEOM_BOX, halfExtents=half, rgbaColor=[0, 0, 0, 0])
        self.ground_for_crane = self._call(p.createMultiBody, 0, ground_shape, unseen, [0, 0, -0.05])
        self._call(p.changeDynamics, self.ground_for_crane, -1,
                   lateralFriction=self.frictions["ground_for_tongs"])
        self.joint_index: dict[str, int] = {}
        self.link_index: dict[str, int] = {}
        for i in range(self._call(p.getNumJoints, self.crane)):
            info = self._call(p.getJointInfo, self.crane, i)
            self.joint_index[info[1].decode()] = i
            self.link_index[info[12].decode()] = i
        for link in [-1, *self.link_index.values()]:
            self._call(p.setCollisionFilterPair, self.ground, self.crane, -1, link, 0)
        for name in desc.PASSIVE_JOINTS:
            # Free: no motor; viscous damping so a swing settles.
            self._call(p.setJointMotorControl2, self.crane, self.joint_index[name],
                       p.VELOCITY_CONTROL, force=0)
            self._call(p.changeDynamics, self.crane, self.joint_index[name],
                       jointDamping=desc.PASSIVE_DAMPING)
        for name in ("tong_left_link", "tong_right_link", "rotator_link"):
            self._call(p.changeDynamics, self.crane, self.link_index[name],
                       lateralFriction=self.frictions["tong"])
        self._call(p.changeDynamics, self.crane, self.link_index["bunk_link"],
                   lateralFriction=self.frictions["bunk"])
        # The tongs are synchronised (one cylinder and a link rod on the C4): equal angles.
        sync = self._call(p.createConstraint, self.crane, self.joint_index["tong_left"],
                          self.crane, self.joint_index["tong_right"], p.JOINT_GEAR, [1, 0, 0],
                          [0, 0, 0], [0, 0, 0])
        self._call(p.changeConstraint, sync, gearRatio=-1.0, maxForce=1.0e5, erp=0.2)
        self._grapple_links = {self.link_index[n] for n in GRAPPLE_LINKS}
        self._bunk_link = self.link_index["bunk_link"]

    def _add_log(self, spec, rng) -> int:
        s = self.settings
        radius, length = spec.radius, spec.length
        mass = s.log_density * math.pi * radius**2 * length
        shape = self._call(p.createCollisionShape, p.GEOM_CYLINDER, radius=radius, height=length)
        shade = rng.uniform(0.8, 1.1)
        colour = [min(1.0, 0.55 * shade), min(1.0, 0.38 * shade), min(1.0, 0.22 * shade), 1.0]
        visual = self._call(p.createVisualShape, p.GEOM_CYLINDER, radius=radius, length=length,
                            rgbaColor=colour)
        roll, pitch, yaw = spec.rpy
        rot = rot_z(yaw) @ rot_y(pitch) @ rot_x(roll) @ _LOG_TO_BODY
        body = self._call(p.createMultiBody, mass, shape, visual, list(spec.position),
                          list(quaternion_from_rotation(rot)))
        if self._bark is not None:
            self._call(p.changeVisualShape, body, -1, textureUniqueId=self._bark,
                       rgbaColor=[min(1.0, 1.25 * shade)] * 3 + [1.0])
        self._call(p.setCollisionFilterPair, self.ground_for_crane, body, -1, -1, 0)
        self._call(p.changeDynamics, body, -1, lateralFriction=self.frictions["log"],
                   rollingFriction=self.frictions["log_rolling"], spinningFriction=self.frictions["log_rolling"],
                   restitution=0.0, linearDamping=0.04, angularDamping=0.04,
                   # Resting logs sleep (14x faster with 10 logs); a touch wakes them.
                   activationState=p.ACTIVATION_STATE_ENABLE_SLEEPING)
        return body

    def reset(self, scene: Scene | None = None, seed: int | None = None) -> None:
        """Put the crane at home with the tongs closed, load `scene`'s logs, let them settle."""
        if seed is not None:
            self.seed = seed
        self.load_logs(scene)
        for name, value in {**HOME, **{n: 0.0 for n in desc.PASSIVE_JOINTS}}.items():
            self._call(p.resetJointState, self.crane, self.joint_index[name], value)
        for name in desc.TONG_JOINTS:
            self._call(p.resetJointState, self.crane, self.joint_index[name], 0.0)
        self.set_joint_targets(HOME)
        self.set_grapple(GRAPPLE_HOLD)
        self.step(int(round(self.settings.settle_s * self.settings.physics_hz)))

    def load_logs(self, scene: Scene | None) -> None:
        """Replace the logs by `scene`'s, as they are in the scene (no settling)."""
        # the camera sits where its mount calibration says, give or take (one error per scene;
        # the rendering mirror loads the scene with the same seed, so it has the same error)
        self.extrinsic_error = self.stereo.extrinsic_error(np.random.default_rng([self.seed, 15]))
        self.sun_direction = textures.sun_direction(np.random.default_rng([self.seed, 16]))
        rng = np.random.default_rng(self.seed)
        for body in self._logs:
            self._call(p.removeBody, body)
        self._logs = {}
        self.scene = scene
        for spec in (scene.logs if scene else ()):
            self._logs[self._add_log(spec, rng)] = (spec.id, spec)

    def world_state(self) -> tuple[dict[str, float], dict[int, tuple]]:
        """Every joint angle and every log's (position, quaternion xyzw): enough to mirror the
        world in another client for rendering (apply_snapshot)."""
        logs = {log_id: tuple(self._call(p.getBasePositionAndOrientation, body))
                for body, (log_id, _) in self._logs.items()}
        return self.joint_positions(), logs

    def apply_snapshot(self, t: float, joints: dict[str, float], logs: dict[int, tuple]) -> None:
        """Pose the crane and the logs as given (a rendering mirror; no physics)."""
        self.time = t
        for name, value in joints.items():
            self._call(p.resetJointState, self.crane, self.joint_index[name], value)
        for body, (log_id, _) in self._logs.items():
            if log_id in logs:
                position, orientation = logs[log_id]
                self._call(p.resetBasePositionAndOrientation, body, position, orientation)

    def close(self) -> None:
        if self.client is not None:
            p.disconnect(self.client)
            self.client = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # --- actuation --------------------------------------------------------------------------
    def set_joint_targets(self, targets: dict[str, float],
                          velocities: dict[str, float] | None = None) -> None:
        """PD position targets for actuated joints (clamped to Table 4.2); others keep theirs."""
        s = self.settings
        for name, value in targets.items():
            if name not in desc.ACTUATED_JOINTS:
                raise KeyError(f"{name!r} is not an actuated joint {desc.ACTUATED_JOINTS}")
            value = desc.clamp_to_limits(name, float(value))
            self._targets[name] = value
            self._call(p.setJointMotorControl2, self.crane, self.joint_index[name],
                       p.POSITION_CONTROL, targetPosition=value,
                       targetVelocity=float((velocities or {}).get(name, 0.0)),
                       positionGain=s.position_gain, velocityGain=s.velocity_gain,
                       force=desc.MAX_EFFORT[name], maxVelocity=desc.MAX_VELOCITY[name])

    def set_grapple(self, command: int) -> None:
        """0 open, 1 close, 2 hold: the tongs move at their speed until blocked, with full force."""
        if command not in (GRAPPLE_OPEN, GRAPPLE_CLOSE, GRAPPLE_HOLD):
            raise ValueError(f"grapple command must be 0 open, 1 close or 2 hold, got {command!r}")
        self.grapple_command = command
        speed = {GRAPPLE_OPEN: 1.0, GRAPPLE_CLOSE: -1.0, GRAPPLE_HOLD: 0.0}[command]
        for name in desc.TONG_JOINTS:
            self._call(p.setJointMotorControl2, self.crane, self.joint_index[name],
                       p.VELOCITY_CONTROL, targetVelocity=speed * desc.MAX_VELOCITY[name],
                       force=desc.MAX_EFFORT[name])

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self._call(p.stepSimulation)
        self.steps += n
        self.time = self.steps * self.dt

    def move_joints(self, targets: dict[str, float], duration_s: float,
                    settle_s: float = 0.0) -> None:
        """Feed setpoints along a smooth (cosine) path from the current targets over duration_s,
        then hold for settle_s: what the trajectory service does, for in-process use."""
        start = {k: self._targets.get(k, self.joint_positions()[k]) for k in targets}
        steps = max(1, int(round(duration_s / self.dt)))
        for i in range(1, steps + 1):
            blend = 0.5 - 0.5 * math.cos(math.pi * i / steps)
            self.set_joint_targets({k: start[k] + blend * (targets[k] - start[k])
                                    for k in targets})
            self.step()
        self.step(int(round(settle_s / self.dt)))

    # --- measurement ------------------------------------------------------------------------
    def joint_positions(self, names=desc.ALL_JOINTS) -> dict[str, float]:
        states = self._call(p.getJointStates, self.crane, [self.joint_index[n] for n in names])
        return {n: s[0] for n, s in zip(names, states)}

    def joint_velocities(self, names=desc.ALL_JOINTS) -> dict[str, float]:
        states = self._call(p.getJointStates, self.crane, [self.joint_index[n] for n in names])
        return {n: s[1] for n, s in zip(names, states)}

    def encoder_joints(self) -> dict[str, float]:
        """What the encoders measure: the actuated joints only."""
        return self.joint_positions(desc.ACTUATED_JOINTS)

    def logs(self) -> list[LogState]:
        out = []
        for body, (log_id, spec) in self._logs.items():
            pos, quat = self._call(p.getBasePositionAndOrientation, body)
            body_rot = np.array(self._call(p.getMatrixFromQuaternion, quat)).reshape(3, 3)
            out.append(LogState(log_id, spec.length, spec.diameter, np.array(pos),
                                body_rot @ _LOG_TO_BODY.T, spec.pile))
        return sorted(out, key=lambda log: log.id)

    def log_body(self, log_id: int) -> int:
        for body, (lid, _) in self._logs.items():
            if lid == log_id:
                return body
        raise KeyError(f"no log {log_id} in the plant")

    def grapple_truth(self) -> GrappleTruth:
        """True tong opening and the logs held: clear of the ground, and touching the grapple or
        riding on a held log (higher than it and touching nothing of the crane): a log on top of a
        load, clear of the tongs, is carried too (yard seed 914 had a load of three judged two
        while all three arrived in the bunk)."""
        tongs = self.joint_positions(desc.TONG_JOINTS)
        opening = 100.0 * sum(desc.GRAPPLE.tip_across(a) for a in tongs.values())
        grounded = {c[2] for c in self._call(p.getContactPoints, self.ground)}
        held = []
        for body in self._logs:
            if body not in grounded and any(c[3] in self._grapple_links for c in
                                            self._call(p.getContactPoints, self.crane, body)):
                held.append(body)
        frontier = list(held)
        while frontier:
            below = frontier.pop()
            z = self._call(p.getBasePositionAndOrientation, below)[0][2]
            for c in self._call(p.getContactPoints, below):
                rider = c[2]
                if (rider in self._logs and rider not in held and rider not in grounded
                        and self._call(p.getBasePositionAndOrientation, rider)[0][2] > z
                        and not self._call(p.getContactPoints, self.crane, rider)):
                    held.append(rider)
                    frontier.append(rider)
        return GrappleTruth(opening, sorted(self._logs[body][0] for body in held))

    def min_separation(self) -> float:
        """Smallest signed distance (m) between any two logs or a log and the ground
        (negative = interpenetration): a check on scene plausibility."""
        bodies = list(self._logs)
        worst = math.inf
        for i, a in enumerate(bodies):
            for b in bodies[i + 1:] + [self.ground]:
                for c in self._call(p.getClosestPoints, a, b, 0.01):
                    worst = min(worst, c[8])
        return worst

    # --- cameras ----------------------------------------------------------------------------
    def crane_intrinsics(self) -> PinholeCamera:
        c = self.cameras
        fx, fy, cx, cy = desc.ZED2I.intrinsics(c.width, c.height)
        return PinholeCamera(c.width, c.height, fx, fy, cx, cy)

    def _render(self, pose: np.ndarray, k: PinholeCamera):
        near, far = 0.1, self.cameras.render_far_m
        if self._egl is not None:
            renderer, k_render = p.ER_BULLET_HARDWARE_OPENGL, k
        else:
            renderer, k_render = p.ER_TINY_RENDERER, cam.tiny_renderer_intrinsics(k)
        light = {} if self.stereo.ideal else {"lightDirection": self.sun_direction,
                                              "shadow": int(self.cameras.shadows)}
        _, _, rgba, depth, seg = self._call(
            p.getCameraImage, k.width, k.height, cam.view_matrix(pose),
            cam.projection_matrix(k_render, near, far), renderer=renderer,
            flags=p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX, **({"shadow": 0} | light))
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(k.height, k.width, 4)[:, :, :3].copy()
        z = cam.metric_depth(np.asarray(depth).reshape(k.height, k.width), near, far,
                             (desc.ZED2I.near, desc.ZED2I.far))
        seg = np.asarray(seg, dtype=np.int64).reshape(k.height, k.width)
        objects = np.where(seg >= 0, seg & ((1 << 24) - 1), -1)
        links = np.where(seg >= 0, (seg >> 24) - 1, -2)
        return rgb, z, objects, links

    def camera_pose(self) -> np.ndarray:
        """Where the pipeline believes the camera is: encoder FK and the nominal mount."""
        return self.kinematics.camera_pose(self.encoder_joints())

    def true_camera_pose(self) -> np.ndarray:
        """Where the camera is (the rendering's viewpoint): off the believed pose by the mount's
        calibration error."""
        return self.camera_pose() @ self.extrinsic_error

    def _sensed(self, rgb: np.ndarray, depth: np.ndarray, k: PinholeCamera, stream: int):
        """The render as the stereo camera gives it; the same scene seed and time, the same noise."""
        rng = np.random.default_rng([self.seed, stream, int(round(self.time * 1e3))])
        depth, rgb = self.stereo.apply(depth, rgb, k, rng)
        return rgb, depth

    def render_crane_camera(self) -> CameraFrame:
        """The crane ZED 2i frame; segmentation holds log ids, CRANE_ID, BUNK_ID or -1."""
        pose, k = self.camera_pose(), self.crane_intrinsics()
        rgb, depth, objects, links = self._render(self.true_camera_pose(), k)
        rgb, depth = self._sensed(rgb, depth, k, 1)
        ids = np.full(objects.shape, BACKGROUND_ID, dtype=np.int32)
        ids[objects == self.crane] = CRANE_ID
        ids[(objects == self.crane) & (links == self._bunk_link)] = BUNK_ID
        for body, (log_id, _) in self._logs.items():
            ids[objects == body] = log_id
        return CameraFrame(rgb, depth, ids, k, pose, self.time)

    def grapple_window(self) -> tuple[float, float, float] | None:
        """Crop of the crane frame around the grapple centre known from encoder FK (plumb)."""
        pose, k = self.camera_pose(), self.crane_intrinsics()
        centre = self.kinematics.grapple_centre(self.encoder_joints())
        # Centre the crop between the rotator and the tong tips, where the load hangs.
        centre = centre + np.array([0.0, 0.0, 0.35])
        point_cam = pose[:3, :3].T @ (centre - pose[:3, 3])
        return cam.crop_window(k, point_cam, self.cameras.grapple_window_m)

    def render_grapple_camera(self, held_ids: list[int] | None = None) -> CameraFrame | None:
        """The grapple view: classes 0 background, 1 grapple, 2 held logs (`held_ids`, default
        from the contacts now). None when the grapple is behind the camera."""
        window = self.grapple_window()
        if window is None:
            return None
        pose = self.camera_pose()
        k = cam.cropped_intrinsics(self.crane_intrinsics(), window, self.cameras.grapple_size)
        rgb, depth, objects, links = self._render(self.true_camera_pose(), k)
        rgb, depth = self._sensed(rgb, depth, k, 2)
        classes = np.zeros(objects.shape, dtype=np.int32)
        grapple = (objects == self.crane) & np.isin(links, list(self._grapple_links))
        classes[grapple] = GRAPPLE_CLASS
        held = self.grapple_truth().held_ids if held_ids is None else held_ids
        for body, (log_id, _) in self._logs.items():
            if log_id in held:
                classes[objects == body] = HELD_LOG_CLASS
        return CameraFrame(rgb, depth, classes, k, pose, self.time, window)

