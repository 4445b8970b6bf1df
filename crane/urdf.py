"""Generate the crane URDF from the description (DH table, ranges, masses, grapple, camera, bunk).

Link i carries DH frame i, so a URDF joint's origin is Rx(alpha) Tx(a) Rz(offset) Tz(d) and it
turns (or slides) about its local z: pinocchio and pybullet then reproduce the DH chain exactly.
`python -m crane.urdf` rewrites crane/crane.urdf; a test checks the committed file is current.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import description as desc

URDF_PATH = Path(__file__).with_name("crane.urdf")


def rot_x(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def rpy_from_matrix(rot: np.ndarray) -> tuple[float, float, float]:
    """URDF roll-pitch-yaw (R = Rz(yaw) Ry(pitch) Rx(roll)) of a rotation matrix."""
    pitch = math.atan2(-rot[2, 0], math.hypot(rot[0, 0], rot[1, 0]))
    if math.hypot(rot[0, 0], rot[1, 0]) < 1e-12:   # gimbal lock: fold roll into yaw
        return 0.0, pitch, math.atan2(-rot[0, 1], rot[1, 1])
    return math.atan2(rot[2, 1], rot[2, 2]), pitch, math.atan2(rot[1, 0], rot[0, 0])


def dh_joint_origin(row: desc.DHRow) -> tuple[np.ndarray, np.ndarray]:
    """Translation and rotation of Rx(alpha) Tx(a) Rz(offset) Tz(d) (the joint's zero pose)."""
    rot = rot_x(row.alpha) @ rot_z(row.theta_offset)
    xyz = np.array([row.a, 0.0, 0.0]) + row.d * (rot_x(row.alpha) @ np.array([0.0, 0.0, 1.0]))
    return xyz, rot


@dataclass
class Box:
    centre: np.ndarray
    rot: np.ndarray
    size: np.ndarray   # full extents along the box's own axes

    @property
    def volume(self) -> float:
        return float(np.prod(self.size))


def box_between(p0, p1, section: tuple[float, float], up=(0.0, 0.0, 1.0)) -> Box:
    """A box whose x axis runs from p0 to p1, with cross-section (y, z) extents `section`."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    x = axis / length
    up = np.asarray(up, float)
    if abs(float(np.dot(up, x))) > 0.95:
        up = np.array([1.0, 0.0, 0.0]) if abs(x[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    y = np.cross(up, x)
    y /= np.linalg.norm(y)
    z = np.cross(x, y)
    return Box(0.5 * (p0 + p1), np.column_stack([x, y, z]), np.array([length, *section]))


def box_at(centre, size) -> Box:
    return Box(np.asarray(centre, float), np.eye(3), np.asarray(size, float))


@dataclass
class Link:
    name: str
    mass: float = 0.0
    boxes: list[Box] = field(default_factory=list)
    colour: str = "crane"


def inertia_of(boxes: list[Box], mass: float) -> tuple[np.ndarray, np.ndarray]:
    """Centre of mass and inertia tensor (about it) of solid boxes sharing `mass` by volume."""
    volumes = np.array([b.volume for b in boxes])
    masses = mass * volumes / volumes.sum()
    com = sum(m * b.centre for m, b in zip(masses, boxes)) / mass
    inertia = np.zeros((3, 3))
    for m, b in zip(masses, boxes):
        sx, sy, sz = b.size
        local = np.diag([sy**2 + sz**2, sx**2 + sz**2, sx**2 + sy**2]) * m / 12.0
        offset = b.centre - com
        inertia += b.rot @ local @ b.rot.T + m * (np.dot(offset, offset) * np.eye(3)
                                                  - np.outer(offset, offset))
    return com, inertia


COLOURS = {"crane": "0.85 0.55 0.05 1", "grapple": "0.25 0.25 0.25 1",
           "bunk": "0.35 0.35 0.40 1", "stick": "0.2 0.2 0.2 1"}


def _f(value: float) -> str:
    return repr(float(value)) if value != 0 else "0"


def _vec(values) -> str:
    return " ".join(_f(v) for v in values)


def _origin(xyz, rot) -> str:
    return f'<origin xyz="{_vec(xyz)}" rpy="{_vec(rpy_from_matrix(np.asarray(rot)))}"/>'


def _link_xml(link: Link) -> str:
    lines = [f'  <link name="{link.name}">']
    if link.mass <= 0:
        # A token inertial so that pybullet does not give frame-only links its default 1 kg.
        lines += ["    <inertial>", '      <origin xyz="0 0 0" rpy="0 0 0"/>',
                  '      <mass value="0.001"/>',
                  '      <inertia ixx="1e-06" ixy="0" ixz="0" iyy="1e-06" iyz="0" izz="1e-06"/>',
                  "    </inertial>"]
    else:
        com, inertia = inertia_of(link.boxes, link.mass)
        lines += [
            "    <inertial>",
            f'      <origin xyz="{_vec(com)}" rpy="0 0 0"/>',
            f'      <mass value="{_f(link.mass)}"/>',
            f'      <inertia ixx="{inertia[0, 0]:.6g}" ixy="{inertia[0, 1]:.6g}" '
            f'ixz="{inertia[0, 2]:.6g}" iyy="{inertia[1, 1]:.6g}" iyz="{inertia[1, 2]:.6g}" '
            f'izz="{inertia[2, 2]:.6g}"/>',
            "    </inertial>",
        ]
    for box in link.boxes:
        geometry = f'<geometry><box size="{_vec(np.round(box.size, 6))}"/></geometry>'
        origin = _origin(np.round(box.centre, 9), box.rot)
        lines.append(f"    <visual>{origin}{geometry}"
                     f'<material name="{link.colour}"/></visual>')
        lines.append(f"    <collision>{origin}{geometry}</collision>")
    lines.append("  </link>")
    return "\n".join(lines)


def _joint_xml(name, kind, parent, child, xyz, rot, axis=(0, 0, 1), limits=None,
               effort=0.0, velocity=0.0, damping=0.0) -> str:
    lines = [f'  <joint name="{name}" type="{kind}">', f"    {_origin(xyz, rot)}",
             f'    <parent link="{parent}"/>', f'    <child link="{child}"/>']
    if kind != "fixed":
        lines.append(f'    <axis xyz="{_vec(axis)}"/>')
        if limits is not None:
            lines.append(f'    <limit lower="{_f(limits[0])}" upper="{_f(limits[1])}" '
                         f'effort="{_f(effort)}" velocity="{_f(velocity)}"/>')
        if damping:
            lines.append(f'    <dynamics damping="{_f(damping)}" friction="0"/>')
    lines.append("  </joint>")
    return "\n".join(lines)


def camera_optical_rotation(mount: desc.CameraMount) -> np.ndarray:
    """Optical frame (x right, y down, z forward) in the parent frame (z up)."""
    cp, sp = math.cos(mount.pitch_down), math.sin(mount.pitch_down)
    cy, sy = math.cos(mount.yaw), math.sin(mount.yaw)
    forward = np.array([cp * cy, cp * sy, -sp])
    right = np.array([sy, -cy, 0.0])
    down = np.cross(forward, right)
    return np.column_stack([right, down, forward])


def _arm_links() -> list[Link]:
    g = desc.GRAPPLE
    m = desc.LINK_MASSES
    slew = Link("slew_link", m["slew_link"], [
        box_between((0, 0, -0.55), (0, 0, 0.12), (0.42, 0.42)),           # slew housing
        box_between((0.05, 0, 0.0), (0.45, 0, 0.0), (0.30, 0.30)),         # boom foot
    ])
    main_boom = Link("main_boom_link", m["main_boom_link"], [
        box_between((-0.15, 0, 0), (3.20, 0, 0), (0.26, 0.20), up=(0, 1, 0)),
    ])
    outer_boom = Link("outer_boom_link", m["outer_boom_link"], [
        box_between((0, 0.25, 0), (0, -2.30, 0), (0.22, 0.18), up=(1, 0, 0)),
    ])
    telescope = Link("telescope_link", m["telescope_link"], [
        box_between((0, 0, -1.95), (0, 0, 0.10), (0.14, 0.12), up=(1, 0, 0)),
    ])
    pitch_link = Link("grapple_pitch_link", m["grapple_pitch_link"], [
        box_between((0.03, 0, 0), (-0.165, 0, 0), (0.08, 0.08)),
    ], "grapple")
    roll_link = Link("grapple_roll_link", m["grapple_roll_link"], [
        box_between((0, 0.02, 0), (0, 0.452, 0), (0.16, 0.16), up=(1, 0, 0)),
    ], "grapple")
    hx, hy, hz = g.head_size
    rotator = Link("rotator_link", m["rotator_link"], [
        box_at((0, 0, 0.5 * hz + 0.02), (hx, hy, hz)),
    ], "grapple")
    tongs = []
    section = (g.tong_thickness, g.tong_width)   # (in the closing plane, along the hinge)
    for side, offsets, sign in zip(desc.TONG_JOINTS, g.finger_offsets, (1.0, -1.0)):
        boxes = []
        for x in offsets:
            x = sign * x            # the right tong's frame is turned half a turn about z7
            elbow = (x, g.elbow[0], g.elbow[1])
            tip = (x, g.elbow[0] + g.tip[0], g.elbow[1] + g.tip[1])
            boxes += [box_between((x, 0, 0), elbow, section, up=(1, 0, 0)),
                      box_between(elbow, tip, section, up=(1, 0, 0))]
        tongs.append(Link(f"{side}_link", m[f"{side}_link"], boxes, "grapple"))
    return [slew, main_boom, outer_boom, telescope, pitch_link, roll_link, rotator, *tongs]


def _bunk_link() -> Link:
    b = desc.BUNK
    cx, cy = b.centre
    boxes = []
    for x in b.bolster_x:
        boxes.append(box_at((x, cy, 0.5 * b.bed_height), (b.bolster_section, b.width,
                                                          b.bed_height)))
        for side in (-1, 1):
            y = cy + side * (0.5 * b.width - 0.5 * b.stake_section)
            boxes.append(box_at((x, y, b.bed_height + 0.5 * b.stake_height),
                                (b.stake_section, b.stake_section, b.stake_height)))
    return Link("bunk_link", 0.0, boxes, "bunk")


def build_urdf() -> str:
    """The URDF text of the crane, its camera and the bunk."""
    links = _arm_links()
    by_name = {link.name: link for link in links}
    base = Link("base_link", 0.0, [box_between((-0.06, 0, 0.0), (-0.06, 0, 0.82), (0.50, 0.50))])
    mount = desc.CAMERA_MOUNT
    stick = Link("camera_stick_link", 0.0, [
        box_between((mount.xyz[0], mount.xyz[1], -0.45),
                    (mount.xyz[0] - 0.05, mount.xyz[1], mount.xyz[2] - 0.12), (0.06, 0.06)),
        box_between((0.0, 0.2, -0.45), (mount.xyz[0], mount.xyz[1], -0.45), (0.08, 0.08)),
    ], "stick")
    parts = ['<?xml version="1.0"?>',
             "<!-- Generated by crane/urdf.py from crane/description.py; do not edit. -->",
             '<robot name="palms_471_c4">']
    parts += [f'  <material name="{n}"><color rgba="{c}"/></material>' for n, c in COLOURS.items()]
    parts.append(_link_xml(base))
    parent = "base_link"
    child_of = {row.joint: f"{row.joint}_link" for row in desc.DH_TABLE}
    for row in desc.DH_TABLE:
        xyz, rot = dh_joint_origin(row)
        child = child_of[row.joint]
        parts.append(_link_xml(by_name[child]))
        if row.joint in desc.PASSIVE_JOINTS:
            parts.append(_joint_xml(row.joint, "revolute", parent, child, xyz, rot,
                                    limits=(-desc.PASSIVE_LIMIT, desc.PASSIVE_LIMIT),
                                    effort=0.0, velocity=10.0, damping=desc.PASSIVE_DAMPING))
        else:
            kind = "prismatic" if row.prismatic else "revolute"
            parts.append(_joint_xml(row.joint, kind, parent, child, xyz, rot,
                                    limits=desc.JOINT_LIMITS[row.joint],
                                    effort=desc.MAX_EFFORT[row.joint],
                                    velocity=desc.MAX_VELOCITY[row.joint]))
        parent = child
    g = desc.GRAPPLE
    for side, sign in zip(desc.TONG_JOINTS, (1.0, -1.0)):
        # The right tong is the left one turned half a turn about z7, so both open positive.
        parts.append(_link_xml(by_name[f"{side}_link"]))
        parts.append(_joint_xml(side, "revolute", "rotator_link", f"{side}_link",
                                (0.0, sign * g.pivot[0], g.pivot[1]),
                                rot_z(0.0 if sign > 0 else math.pi), axis=(-1, 0, 0),
                                limits=g.tong_limits, effort=desc.MAX_EFFORT[side],
                                velocity=desc.MAX_VELOCITY[side]))
    # Frames without bodies: the boom tip, the grasp centre, the camera optical frame.
    for name, parent_link, xyz, rot in (
        ("boom_tip", "telescope_link", (0, 0, 0), np.eye(3)),
        ("grasp_centre", "rotator_link", (0, 0, g.grasp_depth), np.eye(3)),
        ("camera_optical_frame", mount.parent_link, mount.xyz, camera_optical_rotation(mount)),
    ):
        parts.append(_link_xml(Link(name)))
        parts.append(_joint_xml(f"{name}_joint", "fixed", parent_link, name, xyz, rot))
    parts.append(_link_xml(stick))
    parts.append(_joint_xml("camera_stick_joint", "fixed", "slew_link", "camera_stick_link",
                            (0, 0, 0), np.eye(3)))
    parts.append(_link_xml(_bunk_link()))
    parts.append(_joint_xml("bunk_joint", "fixed", "base_link", "bunk_link", (0, 0, 0), np.eye(3)))
    parts.append("</robot>")
    return "\n".join(parts) + "\n"


def write_urdf(path: Path = URDF_PATH) -> Path:
    path.write_text(build_urdf())
    return path


if __name__ == "__main__":
    print(write_urdf())
