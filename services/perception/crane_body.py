"""The crane's own body (and the bunk fixed to it) in the camera's view, from the URDF's collision
boxes placed by encoder forward kinematics: those pixels are the machine, never logs."""
from __future__ import annotations

import numpy as np

from crane.description import GRAPPLE, TONG_JOINTS
from crane.urdf import URDF_PATH


class CraneBody:
    def __init__(self, crane_model, margin: float = 0.05):
        """crane_model: crane.kinematics.CraneModel; margin (m) added to every box half-size."""
        import pinocchio as pin

        self._pin = pin
        self.crane = crane_model
        self.geom = pin.buildGeomFromUrdf(crane_model.model, str(URDF_PATH), pin.COLLISION)
        self.geom_data = self.geom.createData()
        self.half = np.array([o.geometry.halfSide for o in self.geom.geometryObjects]) + margin
        names = crane_model.model.names
        self.on_tong = [names[o.parentJoint] in TONG_JOINTS for o in self.geom.geometryObjects]

    def boxes(self, joints: dict[str, float]) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """(rotation, centre, half-size) of every box; the grapple hanging plumb and the tongs,
        which have no encoders, both fully open and fully closed."""
        pin = self._pin
        out = []
        for n, tong in enumerate(GRAPPLE.tong_limits):
            values = {k: float(v) for k, v in joints.items() if k not in TONG_JOINTS}
            values.update({name: tong for name in TONG_JOINTS})
            q = self.crane.configuration(values, plumb=True)
            pin.forwardKinematics(self.crane.model, self.crane.data, q)
            pin.updateGeometryPlacements(self.crane.model, self.crane.data, self.geom, self.geom_data)
            for placement, half, on_tong in zip(self.geom_data.oMg, self.half, self.on_tong):
                if n == 0 or on_tong:   # only the tongs move between the two
                    out.append((placement.rotation.copy(), placement.translation.copy(), half))
        return out

    def inside(self, points: np.ndarray, joints: dict[str, float]) -> np.ndarray:
        """(N,) bool: points (base frame) inside a box of the crane or the bunk."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        hit = np.zeros(len(pts), dtype=bool)
        for rot, centre, half in self.boxes(joints):
            reach = np.abs(rot) @ half          # half-size of the box's axis-aligned bounds
            lo, hi = centre - reach, centre + reach
            near = np.flatnonzero((pts[:, 0] >= lo[0]) & (pts[:, 0] <= hi[0]) & (pts[:, 1] >= lo[1])
                                  & (pts[:, 1] <= hi[1]) & (pts[:, 2] >= lo[2]) & (pts[:, 2] <= hi[2]))
            if len(near):
                local = (pts[near] - centre) @ rot
                hit[near[np.all(np.abs(local) <= half, axis=1)]] = True
        return hit
