"""The viz service's logic, without Zenoh: joint states to link transforms (tf), and the pipeline's
messages to markers. services/viz/service.py only wires keys to these objects.

- `CraneTf`: the newest joint states -> one tf2_msgs/TFMessage of every URDF link in its parent's
  frame (pinocchio forward kinematics of crane/crane.urdf from the encoders; the passive pitch and
  roll joints hang plumb, the tongs at 0: no encoder reads them).
- `Scene`: logs (the newest perception frame's, for `frame_logs_s`), the yard map's logs (to load,
  and left with their reasons), the piles (the target marked), the newest grasp, and the crane's and
  the bunk's boxes as the URDF draws them (in their link frames, frame-locked: they move with tf).
  Each message is turned into markers as it arrives, so a malformed one is refused at once.
"""
from __future__ import annotations

import math
import threading
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cameras.frames import quaternion_from_rotation, rotation_from_quaternion, rotation_from_rpy
from crane import description as desc
from crane.kinematics import CraneModel
from crane.urdf import URDF_PATH
from schemas import codec, frames

T = codec.msgtype
GEO = "geometry_msgs/msg/"
Marker = T("visualization_msgs/msg/Marker")
ALONG_X = rotation_from_rpy(0.0, math.pi / 2, 0.0)   # a marker cylinder's axis is z; a log's is x

# RGBA
LOG_SEEN = (0.62, 0.42, 0.20, 0.95)
LOG_MAPPED = (0.45, 0.70, 0.30, 0.55)
LOG_LEFT = (0.55, 0.55, 0.55, 0.45)
PILE = (0.25, 0.45, 0.85, 0.20)
TARGET = (0.95, 0.45, 0.10, 0.30)
GRASP = (0.10, 0.80, 0.20, 1.0)
TEXT = (1.0, 1.0, 1.0, 1.0)
GRASP_BAR_M = 0.8   # length of the grasp's hinge-axis bar


# --- tf

class CraneTf:
    """Link transforms from encoder forward kinematics; `tick` answers only for new joint states."""

    def __init__(self, model: CraneModel | None = None):
        import pinocchio as pin
        self.model = model or CraneModel()
        all_frames = self.model.model.frames
        self.links: list[tuple[str, str]] = []   # (parent link, link), parents first
        for frame in all_frames:
            if frame.type != pin.FrameType.BODY or frame.name == frames.BASE:
                continue
            parent = all_frames[frame.parentFrame]
            while parent.type != pin.FrameType.BODY:
                parent = all_frames[parent.parentFrame]
            self.links.append((parent.name, frame.name))
        self._names = tuple(dict.fromkeys([frames.BASE] + [child for _, child in self.links]))
        self._lock = threading.Lock()
        self._joints: dict[str, float] | None = None
        self._stamp = 0.0
        self._sent_stamp: float | None = None

    def on_joint_states(self, msg) -> None:
        """Keep the newest joint states; ValueError for a message that cannot drive the model."""
        names, positions = list(msg.name), np.asarray(msg.position, dtype=float)
        if len(names) != len(positions):
            raise ValueError(f"joint_states: {len(names)} names but {len(positions)} positions")
        joints = dict(zip(names, positions.tolist()))
        missing = [j for j in desc.ACTUATED_JOINTS if j not in joints]
        if missing:
            raise ValueError(f"joint_states: no {missing}")
        if not all(math.isfinite(joints[j]) for j in desc.ACTUATED_JOINTS):
            raise ValueError("joint_states: a non-finite position")
        encoded = {j: joints[j] for j in desc.ACTUATED_JOINTS}
        encoded.update({j: joints[j] for j in desc.TONG_JOINTS if j in joints and math.isfinite(joints[j])})
        with self._lock:
            self._joints, self._stamp = encoded, codec.seconds(msg.header.stamp)

    def transforms(self, joints) -> list[tuple[str, str, np.ndarray]]:
        """(parent, child, 4x4 pose of the child in the parent) for every link."""
        poses = self.model.frame_poses(joints, self._names, plumb=True)
        return [(parent, child, np.linalg.inv(poses[parent]) @ poses[child]) for parent, child in self.links]

    def tick(self):
        """The TFMessage for joint states not sent yet, else None."""
        with self._lock:
            if self._joints is None or self._stamp == self._sent_stamp:
                return None
            joints, stamp = dict(self._joints), self._stamp
            self._sent_stamp = stamp
        return tf_message(stamp, self.transforms(joints))


def tf_message(t: float, transforms):
    out = []
    for parent, child, pose in transforms:
        x, y, z = (float(v) for v in pose[:3, 3])
        qx, qy, qz, qw = quaternion_from_rotation(pose[:3, :3])
        out.append(T(GEO + "TransformStamped")(
            header=codec.header(t, parent), child_frame_id=child,
            transform=T(GEO + "Transform")(translation=T(GEO + "Vector3")(x=x, y=y, z=z),
                                           rotation=T(GEO + "Quaternion")(x=qx, y=qy, z=qz, w=qw))))
    return T("tf2_msgs/msg/TFMessage")(transforms=out)


# --- markers

def marker(ns: str, ident: int, kind: int, t: float = 0.0, *, position=(0.0, 0.0, 0.0), rot=None,
           scale=(1.0, 1.0, 1.0), rgba=(1.0, 1.0, 1.0, 1.0), frame_id: str = frames.BASE, text: str = "",
           points=(), frame_locked: bool = False, action: int = Marker.ADD):
    """One visualization_msgs/Marker with every field filled (no texture, no mesh)."""
    quaternion = quaternion_from_rotation(np.eye(3) if rot is None else rot)
    r, g, b, a = (float(v) for v in rgba)
    return Marker(
        header=codec.header(t, frame_id), ns=ns, id=int(ident), type=int(kind), action=int(action),
        pose=codec.pose(position, quaternion),
        scale=T(GEO + "Vector3")(x=float(scale[0]), y=float(scale[1]), z=float(scale[2])),
        color=T("std_msgs/msg/ColorRGBA")(r=r, g=g, b=b, a=a),
        lifetime=T("builtin_interfaces/msg/Duration")(sec=0, nanosec=0), frame_locked=frame_locked,
        points=[T(GEO + "Point")(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in points], colors=[],
        texture_resource="",
        texture=T("sensor_msgs/msg/CompressedImage")(header=codec.header(0.0), format="",
                                                      data=np.zeros(0, np.uint8)),
        uv_coordinates=[], text=text, mesh_resource="",
        mesh_file=T("visualization_msgs/msg/MeshFile")(filename="", data=np.zeros(0, np.uint8)),
        mesh_use_embedded_materials=False)


@dataclass(frozen=True)
class UrdfBox:
    link: str
    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float]
    size: tuple[float, float, float]
    rgba: tuple[float, float, float, float]


def _floats(text: str | None, default: tuple) -> tuple:
    return tuple(float(v) for v in text.split()) if text else default


def urdf_boxes(path: Path | str = URDF_PATH) -> list[UrdfBox]:
    """Every box visual of the URDF, in its link's frame, with its material's colour."""
    root = ET.parse(path).getroot()
    colours = {m.get("name"): _floats(m.find("color").get("rgba"), (0.7, 0.7, 0.7, 1.0))
               for m in root.iter("material") if m.find("color") is not None}
    boxes = []
    for link in root.findall("link"):
        for visual in link.findall("visual"):
            box = visual.find("geometry/box")
            if box is None:
                continue
            origin = visual.find("origin")
            material = visual.find("material")
            boxes.append(UrdfBox(
                link.get("name"),
                _floats(origin.get("xyz") if origin is not None else None, (0.0, 0.0, 0.0)),
                _floats(origin.get("rpy") if origin is not None else None, (0.0, 0.0, 0.0)),
                _floats(box.get("size"), (0.1, 0.1, 0.1)),
                colours.get(material.get("name") if material is not None else None, (0.7, 0.7, 0.7, 1.0))))
    return boxes


def box_markers(boxes: list[UrdfBox], t: float) -> list:
    """The crane's boxes (ns "crane") and the bunk's (ns "bunk"), frame-locked to their links."""
    out, counts = [], {}
    for box in boxes:
        ns = "bunk" if box.link == "bunk_link" else "crane"
        counts[ns] = counts.get(ns, -1) + 1
        out.append(marker(ns, counts[ns], Marker.CUBE, t, position=box.xyz, rot=rotation_from_rpy(*box.rpy),
                          scale=box.size, rgba=box.rgba, frame_id=box.link, frame_locked=True))
    return out


def _position(point) -> np.ndarray:
    p = np.array([point.x, point.y, point.z], dtype=float)
    if not np.all(np.isfinite(p)):
        raise ValueError(f"non-finite position {p.tolist()}")
    return p


def log_markers(logs, ns: str, rgba, t: float) -> list:
    """Each log as a cylinder along its x axis, its id the log's."""
    out = []
    for log in logs:
        o = log.pose.orientation
        rot = rotation_from_quaternion(o.x, o.y, o.z, o.w)   # ValueError for a zero quaternion
        if not (math.isfinite(log.length) and math.isfinite(log.diameter) and log.length > 0 and log.diameter > 0):
            raise ValueError(f"log {log.id}: length {log.length}, diameter {log.diameter}")
        out.append(marker(ns, log.id, Marker.CYLINDER, t, position=_position(log.pose.position),
                          rot=rot @ ALONG_X, scale=(log.diameter, log.diameter, log.length), rgba=rgba))
    return out


def yard_map_markers(msg, t: float) -> list:
    """The map's logs to load, and the logs left in the yard with their reasons."""
    if len(msg.left_reasons) not in (0, len(msg.left)):
        raise ValueError(f"yard_map: {len(msg.left)} left logs but {len(msg.left_reasons)} reasons")
    out = log_markers(msg.logs, "yard_map", LOG_MAPPED, t) + log_markers(msg.left, "yard_map_left", LOG_LEFT, t)
    for log, reason in zip(msg.left, msg.left_reasons):
        p = _position(log.pose.position)
        out.append(marker("yard_map_left_reasons", log.id, Marker.TEXT_VIEW_FACING, t,
                          position=p + (0.0, 0.0, 0.5), scale=(0.0, 0.0, 0.25), rgba=TEXT, text=reason))
    return out


def pile_markers(msg, t: float) -> list:
    """Each pile as a disc on the ground around its logs, the target orange, with a label."""
    out = []
    for index, cluster in enumerate(msg.clusters):
        centre = _position(cluster.centre)
        reach = [np.linalg.norm(_position(log.pose.position)[:2] - centre[:2]) + 0.5 * log.length
                 for log in cluster.logs]
        radius = max(reach, default=0.5) + 0.2
        target = index == msg.target_index
        out.append(marker("piles", cluster.id, Marker.CYLINDER, t, position=(centre[0], centre[1], 0.02),
                          scale=(2 * radius, 2 * radius, 0.04), rgba=TARGET if target else PILE))
        label = f"pile {cluster.id}: {len(cluster.logs)} logs" + (" (target)" if target else "")
        out.append(marker("pile_labels", cluster.id, Marker.TEXT_VIEW_FACING, t,
                          position=(centre[0], centre[1], centre[2] + 1.0), scale=(0.0, 0.0, 0.3),
                          rgba=TEXT, text=label))
    return out


def grasp_markers(msg, t: float) -> list:
    """An arrow down onto the grasp point, and a bar through it along the tong hinge axis (the
    grasp's yaw: the log's direction; the tongs close across it)."""
    p = _position(msg.position)
    if not math.isfinite(msg.yaw):
        raise ValueError(f"grasp: yaw {msg.yaw}")
    bar = rotation_from_rpy(0.0, 0.0, msg.yaw)
    return [
        marker("grasp", 0, Marker.ARROW, t, points=(p + (0.0, 0.0, 1.2), p), scale=(0.06, 0.14, 0.25),
               rgba=GRASP),
        marker("grasp", 1, Marker.CUBE, t, position=p, rot=bar, scale=(GRASP_BAR_M, 0.08, 0.08),
               rgba=GRASP),
        marker("grasp", 2, Marker.TEXT_VIEW_FACING, t, position=p + (0.0, 0.0, 1.4), scale=(0.0, 0.0, 0.25),
               rgba=TEXT, text=f"grasp q={msg.quality:.2f}"),
    ]


class Scene:
    """The markers of the newest messages; `markers(now)` is one MarkerArray that replaces all."""

    def __init__(self, frame_logs_s: float, boxes: list[UrdfBox] | None = None):
        self.frame_logs_s = frame_logs_s
        self.boxes = urdf_boxes() if boxes is None else boxes
        self._lock = threading.Lock()
        self._parts: dict[str, list] = {}
        self._frame_logs_at: float | None = None

    def _set(self, part: str, markers: list) -> None:
        with self._lock:
            self._parts[part] = markers

    def on_logs(self, msg, now: float) -> None:
        self._set("logs", log_markers(msg.logs, "logs", LOG_SEEN, codec.seconds(msg.header.stamp)))
        with self._lock:
            self._frame_logs_at = now

    def on_yard_map(self, msg) -> None:
        self._set("yard_map", yard_map_markers(msg, codec.seconds(msg.header.stamp)))

    def on_clusters(self, msg) -> None:
        if not -1 <= msg.target_index < len(msg.clusters):
            raise ValueError(f"clusters: target {msg.target_index} of {len(msg.clusters)}")
        self._set("piles", pile_markers(msg, codec.seconds(msg.header.stamp)))

    def on_grasp(self, msg) -> None:
        self._set("grasp", grasp_markers(msg, codec.seconds(msg.header.stamp)))

    def markers(self, now: float):
        """Delete-all, then the crane and bunk, then whatever the newest messages show."""
        with self._lock:
            parts = dict(self._parts)
            if self._frame_logs_at is None or now - self._frame_logs_at > self.frame_logs_s:
                parts.pop("logs", None)
        out = [marker("", 0, 0, now, action=Marker.DELETEALL)] + box_markers(self.boxes, now)
        for part in ("yard_map", "logs", "piles", "grasp"):
            out += parts.get(part, [])
        return T("visualization_msgs/msg/MarkerArray")(markers=out)
