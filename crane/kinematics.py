"""Forward and inverse kinematics of the crane.

Two independent forward models: `dh_forward` computes the modified-DH chain of Table 4.1 directly;
`CraneModel` is pinocchio's model built from crane/crane.urdf (the one the plant simulates). Tests
hold them equal. The IK positions the rotator flange (frame 7) with the grapple hanging plumb: the
boom tip goes 0.617 m above the target point, the slew angle points the boom plane at it, and the
planar three-joint problem (main boom, outer boom, telescope) is solved in closed form for each
telescope extension on a grid; the extension with the widest margin to Table 4.2 wins.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np

from . import description as desc
from .urdf import URDF_PATH

Joints = Mapping[str, float]


class UnreachableError(ValueError):
    """An IK target the crane cannot reach; the message says why."""


# --- direct modified-DH forward kinematics ----------------------------------------------------

def dh_transform(alpha: float, a: float, theta: float, d: float) -> np.ndarray:
    """Rx(alpha) Tx(a) Rz(theta) Tz(d) as a 4x4 matrix."""
    ca, sa = math.cos(alpha), math.sin(alpha)
    ct, st = math.cos(theta), math.sin(theta)
    return np.array([
        [ct, -st, 0.0, a],
        [st * ca, ct * ca, -sa, -d * sa],
        [st * sa, ct * sa, ca, d * ca],
        [0.0, 0.0, 0.0, 1.0],
    ])


def dh_forward(joints: Joints) -> list[np.ndarray]:
    """Base-frame poses of DH frames 1..7 for joint values (radians, metres; missing = 0)."""
    pose = np.eye(4)
    frames = []
    for row in desc.DH_TABLE:
        q = float(joints.get(row.joint, 0.0))
        theta = row.theta_offset + (0.0 if row.prismatic else q)
        d = row.d + (q if row.prismatic else 0.0)
        pose = pose @ dh_transform(row.alpha, row.a, theta, d)
        frames.append(pose)
    return frames


def plumb_passive(joints: Joints) -> dict[str, float]:
    """Passive joint values with the grapple hanging still (z7 along gravity)."""
    return {"grapple_pitch": float(joints["main_boom"]) + float(joints["outer_boom"]),
            "grapple_roll": 0.0}


def plumb_grasp_centre(joints: Joints) -> np.ndarray:
    """Where a held log's axis sits with the grapple hanging plumb (encoder joints only; numpy
    only, CraneModel.grapple_centre's value): grasp_depth straight below the rotator frame."""
    encoded = {k: float(joints.get(k, 0.0)) for k in desc.ACTUATED_JOINTS}
    pivot = dh_forward({**encoded, **plumb_passive(encoded)})[-1][:3, 3]
    return pivot - np.array([0.0, 0.0, desc.GRAPPLE.grasp_depth])


def grapple_yaw(joints: Joints) -> float:
    """Yaw of the tong hinge axis (x7) about base z with the grapple plumb, in [-pi, pi)."""
    return wrap_angle(float(joints["slew"]) - float(joints["rotator"]) + math.pi / 2)


def rotator_for(slew: float, yaw: float) -> float:
    """The rotator angle that points the tong hinge axis along `yaw` at `slew` (grapple_yaw's
    inverse), in [-pi, pi)."""
    return wrap_angle(slew + math.pi / 2 - yaw)


def wrap_angle(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


# --- pinocchio model --------------------------------------------------------------------------

class CraneModel:
    """Pinocchio model of crane/crane.urdf with named-joint forward kinematics."""

    def __init__(self, urdf_path: Path | str = URDF_PATH):
        import pinocchio as pin
        self._pin = pin
        self.model = pin.buildModelFromUrdf(str(urdf_path))
        self.data = self.model.createData()
        self._q_index = {self.model.names[j]: self.model.joints[j].idx_q
                         for j in range(1, self.model.njoints)}
        self._frame_ids = {f.name: i for i, f in enumerate(self.model.frames)}

    @property
    def joint_names(self) -> list[str]:
        return list(self._q_index)

    def configuration(self, joints: Joints, plumb: bool = False) -> np.ndarray:
        """Pinocchio q for named joint values; missing ones are 0 (or plumb for the passives)."""
        values = dict(joints)
        if plumb:
            values.update(plumb_passive(values))
        q = np.zeros(self.model.nq)
        for name, value in values.items():
            try:
                q[self._q_index[name]] = value
            except KeyError:
                raise KeyError(f"unknown joint {name!r}; the crane has {self.joint_names}") from None
        return q

    def frame_poses(self, joints: Joints, names: tuple[str, ...], plumb: bool = False
                    ) -> dict[str, np.ndarray]:
        """Base-frame 4x4 poses of named frames (links or the fixed frames of the URDF)."""
        pin = self._pin
        pin.framesForwardKinematics(self.model, self.data, self.configuration(joints, plumb))
        out = {}
        for name in names:
            try:
                out[name] = self.data.oMf[self._frame_ids[name]].homogeneous.copy()
            except KeyError:
                raise KeyError(f"unknown frame {name!r}") from None
        return out

    def frame_pose(self, joints: Joints, name: str, plumb: bool = False) -> np.ndarray:
        return self.frame_poses(joints, (name,), plumb)[name]

    def camera_pose(self, joints: Joints) -> np.ndarray:
        """Optical frame of the crane camera (z forward, x right, y down) in the base frame.

        It depends on the slew encoder only (the camera rides on the slewing column).
        """
        return self.frame_pose({"slew": float(joints["slew"])}, "camera_optical_frame")

    def grapple_centre(self, joints: Joints) -> np.ndarray:
        """Where a held log's axis sits, assuming the grapple hangs plumb (encoder joints only)."""
        encoded = {k: float(joints[k]) for k in desc.ACTUATED_JOINTS}
        return self.frame_pose(encoded, "grasp_centre", plumb=True)[:3, 3]


# --- inverse kinematics -----------------------------------------------------------------------

SHOULDER_HEIGHT = desc.DH_TABLE[0].d               # main boom pivot above ground
SLEW_AXIS_X = desc.DH_TABLE[0].a                   # slew axis in the base frame (x)
MAIN_BOOM_LENGTH = desc.DH_TABLE[2].a              # main boom pivot to outer boom pivot
OUTER_BOOM_BASE = desc.DH_TABLE[3].d               # outer boom length with the telescope at 0
TELESCOPE_GRID = np.linspace(*desc.JOINT_LIMITS["telescope"], 84)


@dataclass(frozen=True)
class IKSolution:
    joints: dict[str, float]     # slew, main_boom, outer_boom, telescope, rotator + passives
    tip: np.ndarray              # boom tip target (base frame)
    margin: float                # smallest distance to a Table 4.2 limit, as a fraction of range

    def actuated(self) -> dict[str, float]:
        return {k: self.joints[k] for k in desc.ACTUATED_JOINTS}


def _planar_solutions(radial: float, height: float) -> tuple[np.ndarray, ...]:
    """Elbow-up (main_boom, outer_boom) for every telescope extension on the grid."""
    u, v = radial, height - SHOULDER_HEIGHT
    dist2 = u * u + v * v
    outer = OUTER_BOOM_BASE + TELESCOPE_GRID
    cos3 = (dist2 - MAIN_BOOM_LENGTH**2 - outer**2) / (2 * MAIN_BOOM_LENGTH * outer)
    feasible = np.abs(cos3) <= 1.0
    theta3 = -np.arccos(np.clip(cos3, -1.0, 1.0))
    theta2 = math.atan2(v, u) - np.arctan2(outer * np.sin(theta3),
                                           MAIN_BOOM_LENGTH + outer * np.cos(theta3))
    return theta2, theta3, TELESCOPE_GRID, feasible


def _margin(values: np.ndarray, joint: str) -> np.ndarray:
    lo, hi = desc.JOINT_LIMITS[joint]
    return np.minimum(values - lo, hi - values) / (hi - lo)


def solve_ik(point, yaw: float, rotator_hint: float = 0.0, directed: bool = False) -> IKSolution:
    """Joints that put the rotator flange (frame 7) at `point` with grapple yaw `yaw`.

    `yaw` is the direction of the tong hinge axis (the log direction), taken modulo pi; of the
    two rotator angles that give it, the one with the shorter travel from `rotator_hint` inside the
    rotator's range is chosen. `directed`: the hinge axis points along `yaw` itself (placing a
    load held off its centre needs to know which way it hangs). Raises
    UnreachableError with the reason when no joint values inside Table 4.2 reach the point.
    """
    x, y, z = (float(c) for c in point)
    if not all(math.isfinite(c) for c in (x, y, z, yaw)):
        raise UnreachableError(f"target is not finite: point {point}, yaw {yaw}")
    tip_z = z + desc.TIP_TO_ROTATOR
    radial = math.hypot(x - SLEW_AXIS_X, y)
    if radial < 1e-6:
        raise UnreachableError("target is on the slew axis")
    slew = math.atan2(y, x - SLEW_AXIS_X)
    lo, hi = desc.JOINT_LIMITS["slew"]
    if not lo <= slew <= hi:
        raise UnreachableError(f"slew {slew:.3f} rad needed, outside Table 4.2 [{lo}, {hi}]")
    theta2, theta3, d4, feasible = _planar_solutions(radial, tip_z)
    reach = math.hypot(radial, tip_z - SHOULDER_HEIGHT)
    if not feasible.any():
        longest = MAIN_BOOM_LENGTH + OUTER_BOOM_BASE + TELESCOPE_GRID[-1]
        if reach > longest:
            raise UnreachableError(f"target {reach:.3f} m from the main boom pivot, beyond the "
                                   f"{longest:.3f} m reach")
        raise UnreachableError(f"target {reach:.3f} m from the main boom pivot, too close")
    margin = np.minimum(_margin(theta2, "main_boom"), _margin(theta3, "outer_boom"))
    margin = np.where(feasible, margin, -np.inf)
    best = int(np.argmax(margin))
    if margin[best] < 0:
        raise UnreachableError(
            f"no telescope extension keeps main_boom and outer_boom inside Table 4.2 for a tip "
            f"at radius {radial:.3f} m, height {tip_z:.3f} m")
    rotator = rotator_for(slew, yaw)
    alternative = wrap_angle(rotator + math.pi)
    # The rotator turns within Table 4.2's [-pi, pi], it does not wrap: the nearer of the two is
    # the one with the shorter travel inside that range, not the shorter angle around the circle.
    if not directed and abs(alternative - rotator_hint) < abs(rotator - rotator_hint):
        rotator = alternative
    joints = {"slew": slew, "main_boom": float(theta2[best]), "outer_boom": float(theta3[best]),
              "telescope": float(d4[best]), "rotator": rotator}
    joints.update(plumb_passive(joints))
    return IKSolution(joints, np.array([x, y, tip_z]), float(margin[best]))


GROUND_CLEARANCE = 0.01


def solve_grasp_ik(point, yaw: float, rotator_hint: float = 0.0, ground_z: float = 0.0,
                   clearance: float = GROUND_CLEARANCE, directed: bool = False) -> IKSolution:
    """Joints that put the grapple's grasp centre on `point` (a point on a log's axis), tongs
    closing across `yaw`. Frame 7 is raised where needed so that the closing tongs sweep
    `clearance` above `ground_z` instead of digging in (for logs on the ground the grasp centre
    is then a little above the axis)."""
    x, y, z = (float(c) for c in point)
    g = desc.GRAPPLE
    height = max(z + g.grasp_depth, ground_z + g.sweep_depth + clearance)
    return solve_ik((x, y, height), yaw, rotator_hint, directed)
