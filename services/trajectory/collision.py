"""Collision model for planning: the crane's URDF boxes, the bunk, the ground and a carried load.

Pinocchio places the URDF collision boxes for a joint configuration (grapple plumb); coal
computes the distances of the pairs that matter: every moving link against the bunk, the load
space between its stakes and the ground; the grapple (and its load) against the column, the
camera stick and the main boom; the booms against the column.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import coal

from crane import description as desc
from crane.kinematics import CraneModel
from crane.urdf import URDF_PATH

JOINTS = desc.ACTUATED_JOINTS

BOOM_LINKS = ("main_boom_link", "outer_boom_link", "telescope_link")
GRAPPLE_LINKS = ("grapple_pitch_link", "grapple_roll_link", "rotator_link",
                 "tong_left_link", "tong_right_link")
COLUMN_LINKS = ("base_link", "slew_link", "camera_stick_link")
LOAD = "carried_load"
GROUND = "ground"
LOAD_SPACE = "bunk_load_space"


def _load_space_box() -> tuple[coal.Box, pin.SE3]:
    """The space between the bunk's stakes above the bed, where loaded logs lie."""
    b = desc.BUNK
    depth = b.stake_height
    size = np.array([b.length, b.width - 2 * b.stake_section, depth])
    centre = np.array([b.centre[0], b.centre[1], b.bed_height + 0.5 * depth])
    return coal.Box(*size), pin.SE3(np.eye(3), centre)


class CollisionModel:
    """Clearance of a configuration of the actuated joints (ACTUATED_JOINTS order)."""

    def __init__(self, margin: float, ground_clearance: float, load_length: float,
                 load_diameter: float, loaded: bool, crane: CraneModel | None = None):
        self.crane = crane or CraneModel()
        self.margin = margin
        self.ground_clearance = ground_clearance
        self.loaded = loaded
        model = self.crane.model
        geom = pin.buildGeomFromUrdf(model, str(URDF_PATH), pin.GeometryType.COLLISION)
        urdf_objects = list(geom.geometryObjects)

        def ids(links):
            return [i for i, g in enumerate(urdf_objects) if model.frames[g.parentFrame].name in links]

        base = model.getFrameId("base_link")
        ground = geom.addGeometryObject(pin.GeometryObject(
            GROUND, 0, base, pin.SE3.Identity(), coal.Halfspace(np.array([0.0, 0.0, 1.0]), 0.0)))
        box, placement = _load_space_box()
        load_space = geom.addGeometryObject(pin.GeometryObject(LOAD_SPACE, 0, base, placement, box))
        rotator = model.getFrameId("rotator_link")
        # The load's axis lies along x7 at the grasp centre (its cylinder axis is its own z).
        load_pose = pin.SE3(pin.utils.rotate("y", np.pi / 2), np.array([0.0, 0.0, desc.GRAPPLE.grasp_depth]))
        load = geom.addGeometryObject(pin.GeometryObject(
            LOAD, model.frames[rotator].parentJoint, rotator, load_pose, coal.Cylinder(0.5 * load_diameter, load_length)))

        bunk = ids(("bunk_link",))
        boom, grapple, column = ids(BOOM_LINKS), ids(GRAPPLE_LINKS), ids(COLUMN_LINKS)
        moving = boom + grapple + ([load] if loaded else [])
        gripper_side = grapple + ([load] if loaded else [])
        thresholds = []
        for a in moving:
            for b in bunk + [load_space]:
                thresholds.append(((a, b), margin))
            thresholds.append(((a, ground), ground_clearance))
        for a in gripper_side:
            for b in column + ids(("main_boom_link",)):
                thresholds.append(((a, b), margin))
        for a in ids(("outer_boom_link", "telescope_link")):
            for b in column:
                thresholds.append(((a, b), margin))
        for (a, b), _ in thresholds:
            geom.addCollisionPair(pin.CollisionPair(a, b))
        self.geom = geom
        self.geom_data = pin.GeometryData(geom)
        self.data = model.createData()
        self.thresholds = np.array([t for _, t in thresholds])
        self.pair_names = [(geom.geometryObjects[a].name, geom.geometryObjects[b].name)
                           for (a, b), _ in thresholds]
        self.checks = 0

    def _q(self, joints5) -> np.ndarray:
        return self.crane.configuration(dict(zip(JOINTS, map(float, joints5))), plumb=True)

    def distances(self, joints5) -> np.ndarray:
        """Distance of every checked pair, m (negative when penetrating)."""
        self.checks += 1
        pin.computeDistances(self.crane.model, self.data, self.geom, self.geom_data, self._q(joints5))
        return np.array([r.min_distance for r in self.geom_data.distanceResults])

    def is_valid(self, joints5) -> bool:
        return bool(np.all(self.distances(joints5) > self.thresholds))

    def violations(self, joints5) -> list[str]:
        """The pairs closer than their threshold, as readable text (for refusal reasons)."""
        d = self.distances(joints5)
        return [f"{a}-{b} {dist:.2f} m < {t:.2f} m"
                for (a, b), dist, t in zip(self.pair_names, d, self.thresholds) if dist <= t]
