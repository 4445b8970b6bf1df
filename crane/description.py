"""The one description of the log-loading crane (PALMS 4.71 with a C4 grapple, thesis 4.1).

Everything that needs the crane's geometry reads it from here: the URDF generator, the pinocchio
model, the plant, the CAN bridge (limits), perception (camera extrinsics), trajectory (IK).

Frames follow the modified (Craig) DH convention of Table 4.1: frame i is placed from frame i-1 by
Rx(alpha) Tx(a) Rz(theta + offset) Tz(d). Frame 0 is the crane base frame (z = 0 on the ground,
x forward along the boom at slew 0). Note the slew axis itself sits at x = a1 = -0.06 m in it.
Frame 7 (the rotator flange) has z pointing down when the grapple hangs plumb and x along the tong
hinge axis, so the grapple yaw (the direction a held log lies in) is the yaw of x7.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

# --- Table 4.1 -------------------------------------------------------------------------------


@dataclass(frozen=True)
class DHRow:
    joint: str          # joint name (docs/ARCHITECTURE.md)
    alpha: float        # rad, rotation about x(i-1)
    a: float            # m, translation along x(i-1)
    d: float            # m, translation along z(i) (constant part for the prismatic joint)
    theta_offset: float  # rad, added to the joint variable of a revolute joint
    prismatic: bool = False


DH_TABLE: tuple[DHRow, ...] = (
    DHRow("slew", 0.0, -0.06, 1.364, 0.0),
    DHRow("main_boom", math.pi / 2, 0.0, 0.0, 0.0),
    DHRow("outer_boom", 0.0, 3.049, 0.0, math.pi / 2),
    DHRow("telescope", math.pi / 2, 0.0, 2.16, 0.0, prismatic=True),
    DHRow("grapple_pitch", math.pi / 2, 0.0, 0.0, 0.0),
    DHRow("grapple_roll", math.pi / 2, -0.165, 0.0, math.pi / 2),
    DHRow("rotator", -math.pi / 2, 0.0, 0.452, 0.0),
)

ARM_JOINTS: tuple[str, ...] = tuple(row.joint for row in DH_TABLE)
PASSIVE_JOINTS = ("grapple_pitch", "grapple_roll")
TONG_JOINTS = ("tong_left", "tong_right")
# Actuated and encoded (one CANopen encoder node each); the tongs only take open/close.
ACTUATED_JOINTS = ("slew", "main_boom", "outer_boom", "telescope", "rotator")
ALL_JOINTS = ARM_JOINTS + TONG_JOINTS

# Distance from the boom tip (frame 4/5 origin) down to the rotator flange (frame 7) when plumb:
# |a6| + d7.
TIP_TO_ROTATOR = 0.165 + 0.452

# --- Table 4.2 -------------------------------------------------------------------------------

JOINT_LIMITS: dict[str, tuple[float, float]] = {
    "slew": (-1.745, 1.745),
    "main_boom": (-0.384, 1.309),
    "outer_boom": (-3.086, 0.035),
    "telescope": (0.13, 1.8),
    "rotator": (-math.pi, math.pi),
}
# The passive joints have no range in Table 4.2; the physical C4 link stops swing at about 60 deg.
PASSIVE_LIMIT = 1.05


def clamp_to_limits(joint: str, value: float) -> float:
    lo, hi = JOINT_LIMITS[joint]
    return min(max(value, lo), hi)


# --- grapple (PALMS C4) ----------------------------------------------------------------------


@dataclass(frozen=True)
class GrappleGeometry:
    """Tong geometry in the rotator frame (frame 7: z down, x along the hinge axis).

    Each tong hangs from a pivot beside the head: an upper arm out and down to an elbow, then a
    lower arm curving in under the load. Vectors are (across, down) in metres with the tongs fully
    closed (tong angle 0); opening turns each tong outward about its pivot. The opening is the
    tip-to-tip distance across the hinge axis, negative when the tips have crossed (the tongs
    interleave), as in the thesis' -72.8..146.2 cm range.

    Each tong is two 0.22 m fingers, and the tongs interleave (finger_offsets): together they span
    0.76 m along the hinge axis, which keeps a log held off its centre from pitching out of the
    closed tongs (with one finger per side, a log held 0.25 m from its centre tipped until an end
    touched the ground). It still hangs pitched: about 40 deg when held 0.5 m from its centre
    (a plant probe), so the loading cycle grasps near the middle (coordinator balance_grasps).
    """
    head_size: tuple[float, float, float] = (0.40, 0.40, 0.26)   # x, y, z of the head box
    pivot: tuple[float, float] = (0.22, 0.28)        # across, below frame 7
    elbow: tuple[float, float] = (0.13, 0.40)        # from the pivot, closed
    tip: tuple[float, float] = (-0.714, 0.30)        # from the elbow, closed
    tong_width: float = 0.22                         # one finger, along the hinge axis
    # Finger centres along the hinge axis in frame 7 (x7), left tong then right tong.
    finger_offsets: tuple[tuple[float, ...], tuple[float, ...]] = ((-0.27, 0.09), (-0.09, 0.27))
    tong_thickness: float = 0.06
    opening_min_cm: float = -72.8
    opening_max_cm: float = 146.2
    # Frame 7 goes this far above the axis of the log to be grasped, so the closing tips pass
    # under it (kinematics.solve_grasp_ik also keeps them off the ground, see sweep_depth).
    grasp_depth: float = 1.08

    def _tip_from_pivot(self, angle: float) -> tuple[float, float]:
        y = self.elbow[0] + self.tip[0]
        z = self.elbow[1] + self.tip[1]
        c, s = math.cos(angle), math.sin(angle)
        return y * c + z * s, -y * s + z * c

    def tip_across(self, angle: float) -> float:
        """Signed distance (m) of one tong tip from the centre plane at tong angle `angle`."""
        return self.pivot[0] + self._tip_from_pivot(angle)[0]

    def tip_depth(self, angle: float) -> float:
        """Depth (m) of a tong tip below frame 7 at tong angle `angle`."""
        return self.pivot[1] + self._tip_from_pivot(angle)[1]

    def opening_cm(self, angle: float) -> float:
        """Tip-to-tip opening in cm with both tongs at `angle`."""
        return 200.0 * self.tip_across(angle)

    def angle_for_opening(self, opening_cm: float) -> float:
        """Tong angle giving `opening_cm` (bisection; the opening rises monotonically on 0..1.5)."""
        lo, hi = -0.2, 1.5
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            if self.opening_cm(mid) < opening_cm:
                lo = mid
            else:
                hi = mid
        return 0.5 * (lo + hi)

    @property
    def sweep_depth(self) -> float:
        """Deepest point (m below frame 7) the tong tips pass while closing from fully open:
        frame 7 must stay this high above the ground for the tongs to close freely."""
        hi = self.angle_for_opening(self.opening_max_cm)
        deepest = max(self.tip_depth(hi * i / 200) for i in range(201))
        return deepest + 0.5 * self.tong_thickness

    @property
    def tong_limits(self) -> tuple[float, float]:
        """Joint range of each tong: 0 is fully closed, the upper end fully open."""
        return (0.0, self.angle_for_opening(self.opening_max_cm))


GRAPPLE = GrappleGeometry()

# --- masses (manufacturer-scale figures for a PALMS 4.71 + C4; inertias follow from geometry) --

LINK_MASSES: dict[str, float] = {
    "slew_link": 220.0,         # column top, slew housing, boom lift cylinder
    "main_boom_link": 160.0,
    "outer_boom_link": 110.0,
    "telescope_link": 50.0,
    "grapple_pitch_link": 6.0,  # link between the two passive joints
    "grapple_roll_link": 22.0,  # hanger and rotator housing
    "rotator_link": 45.0,       # grapple head with the tong cylinder
    "tong_left_link": 15.0,
    "tong_right_link": 15.0,
}

# Drive limits for the PD position control (hydraulics are not modelled, thesis 4.2).
MAX_EFFORT: dict[str, float] = {
    "slew": 4.0e4,        # N m
    "main_boom": 2.5e5,   # N m
    "outer_boom": 1.5e5,  # N m
    "telescope": 4.0e4,   # N
    "rotator": 3.0e3,     # N m
    "tong_left": 1.2e4,   # N m at the pivot (about 2e4 N at the jaw)
    "tong_right": 1.2e4,
}
MAX_VELOCITY: dict[str, float] = {
    "slew": 0.6, "main_boom": 0.4, "outer_boom": 0.5, "telescope": 0.5, "rotator": 1.5,
    "tong_left": 1.0, "tong_right": 1.0,
}
# Passive joints: viscous damping (N m s/rad) so a swing settles within about 10 s.
PASSIVE_DAMPING = 200.0

# Parked pose (actuated joints): boom raised, grapple about 3.9 m up and 2.9 m out, above the crane
# camera's view. The trajectory service's home, and the look poses' boom (slew turned).
HOME_JOINTS: dict[str, float] = {"slew": 0.0, "main_boom": 1.2, "outer_boom": -0.6, "telescope": 0.13,
                                 "rotator": 0.0}

# --- camera: ZED 2i on a stick link fixed to the slewing column --------------------------------


@dataclass(frozen=True)
class CameraSpec:
    name: str
    width: int
    height: int
    hfov_deg: float
    near: float   # m, nearest depth the sensor returns
    far: float    # m, farthest depth the sensor returns

    def intrinsics(self, width: int | None = None, height: int | None = None
                   ) -> tuple[float, float, float, float]:
        """fx, fy, cx, cy (pixels, square pixels) for a resolution (default: the native one).

        Pixel coordinates are of pixel centres (u = 0 is the first column's centre), so the
        principal point of a centred image is (w - 1) / 2, as in cameras.pinhole.
        """
        w = width or self.width
        h = height or self.height
        fx = 0.5 * w / math.tan(math.radians(self.hfov_deg) / 2)
        return fx, fx, 0.5 * (w - 1), 0.5 * (h - 1)


# ZED 2i with the 2.1 mm lens, HD720; the depth range of its stereo matcher.
ZED2I = CameraSpec("zed2i", 1280, 720, 110.0, 0.3, 20.0)


@dataclass(frozen=True)
class CameraMount:
    """Pose of the camera's optical frame (z forward, x right, y down) in the slew link frame."""
    parent_link: str
    xyz: tuple[float, float, float]
    pitch_down: float   # rad below horizontal of the optical axis
    yaw: float          # rad about the slew axis, positive to the left (toward +y)


# On a stick above the column top, 1.1 m left of the boom, looking forward (14 deg left) and down
# (40 deg) over the working area. The slew frame is frame 1 (z up, 1.364 m above ground); it turns with slew.
CAMERA_MOUNT = CameraMount("slew_link", (-0.4, 1.1, 1.9), math.radians(40.0), math.radians(14.0))

# --- trailer bunk (fixed, beside the crane, within reach) ---------------------------------------


@dataclass(frozen=True)
class Bunk:
    """A log bunk: two bolsters with stakes; loaded logs lie along its x axis (the base x here)."""
    centre: tuple[float, float] = (0.6, -3.6)   # m in the base frame, floor of the bed
    bed_height: float = 1.0       # top of the bolsters above ground
    length: float = 2.4           # along the logs
    width: float = 2.0            # between the stakes
    bolster_section: float = 0.16
    stake_height: float = 1.2     # above the bed
    stake_section: float = 0.10

    @property
    def bolster_x(self) -> tuple[float, float]:
        cx = self.centre[0]
        return (cx - 0.5 * self.length + 0.3, cx + 0.5 * self.length - 0.3)

    def load_point(self) -> tuple[float, float, float]:
        """Where the grapple drops a load: over the middle of the bed, 1 m above it."""
        return (self.centre[0], self.centre[1], self.bed_height + 1.0)


BUNK = Bunk()

# Working area where the test configurations are laid out (within reach, in the camera's view).
WORKING_AREA_RADIUS = (3.0, 6.0)     # m from the slew axis
WORKING_AREA_BEARING = (-0.6, 0.6)   # rad about the base z axis
