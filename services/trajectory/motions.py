"""Motion requests as sequences of timed steps: grasp (above target, descend, close, lift),
unload (transfer over the bunk and lower, still holding), release (open, rise, return), look
(slew at the home pose), face (turn the load to the camera) and home (return).

Everything is planned before the first setpoint goes out, so an unreachable target or a blocked
path is refused with its reason while the crane is still at rest.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from crane import description as desc
from crane.kinematics import GROUND_CLEARANCE, CraneModel, UnreachableError, grapple_yaw, solve_grasp_ik
from schemas.grapple import CLOSE, HOLD, OPEN

from .collision import CollisionModel
from .planner import PlanningError, plan_path
from .settings import Settings
from .timing import Limits, Shaper, TimedPath, TimingError, shaped, time_path, time_path_optimal

JOINTS = desc.ACTUATED_JOINTS
ACTIONS = ("grasp", "unload", "release", "look", "face", "home", "stop")
# A start in collision rises straight up in steps of this much until it is clear, m.
RISE_STEP_M = 0.2
INWARD_MAX_M = 2.0    # how far a start that cannot rise clear is drawn in towards the slew axis


def tip_clearance(top_z: float, s: Settings) -> float:
    """How far above the ground the tong tips sweep for a grasp point `top_z` high (on the logs'
    top surface). A log lying on the ground is `top_z` thick: the tips must pass below its axis
    to lift it, at most `tip_below_axis_m` below, but a thicker log lets them keep more off the
    ground (a tip that grazes the ground stalls the closing tongs: config 6 of Table 4.3)."""
    return float(np.clip(0.5 * top_z - s.tip_below_axis_m, s.tip_clearance_m[0], s.tip_clearance_m[1]))


def bed_problem(point) -> str:
    """Why the grasp centre cannot drop a load at `point` (base frame, m): outside the bunk's
    bed between the stakes, or below the bed; "" when it can."""
    b = desc.BUNK
    x, y, z = point
    half_x, half_y = 0.5 * b.length, 0.5 * b.width - b.stake_section
    where = f"unload point ({x:.2f}, {y:.2f}, {z:.2f})"
    if abs(x - b.centre[0]) > half_x + 1e-9 or abs(y - b.centre[1]) > half_y + 1e-9:   # the edge is in
        return (f"{where} outside the bunk's bed: x {b.centre[0] - half_x:.2f}..{b.centre[0] + half_x:.2f}, "
                f"y {b.centre[1] - half_y:.2f}..{b.centre[1] + half_y:.2f}")
    if z < b.bed_height:
        return f"{where} below the bunk's bed ({b.bed_height:.2f} m)"
    return ""


class RefusedError(ValueError):
    """A motion the crane will not make; the message is the reason sent back."""


LOAD_TURNS = ("rotator",)     # Step.yielding of the steps where the tongs close on and lift a load


@dataclass
class Step:
    phase: str
    path: TimedPath | None = None      # follow this path
    grapple: int | None = None         # send this GrappleCommand when the step starts
    wait_s: float = 0.0                # then wait this long
    track: bool = True                 # and wait until the measured joints reach the path's end
    # joints the load in the closing tongs may turn off their path here, not a stall: a log
    # closed on at an angle twists the rotator as the tongs align with it, and in 46 yards of
    # three runs creeps failed 19 times on "the crane lags the setpoint by 0.20-0.47 (rotator)", 4 aborting
    # the grasp after two retries (seed 1045 then left a pile of three as failed there twice)
    yielding: tuple[str, ...] = ()

    @property
    def end(self) -> np.ndarray | None:
        return None if self.path is None else self.path.end


def as_vector(joints: dict[str, float]) -> np.ndarray:
    return np.array([float(joints[j]) for j in JOINTS])


class MotionPlanner:
    def __init__(self, settings: Settings, crane: CraneModel | None = None):
        self.settings = s = settings
        self.crane = crane or CraneModel()
        common = dict(margin=s.collision_margin_m, ground_clearance=s.ground_clearance_m,
                      load_length=s.carried_log_length_m, load_diameter=s.carried_log_diameter_m,
                      crane=self.crane)
        self.free = CollisionModel(loaded=False, **common)
        self.loaded = CollisionModel(loaded=True, **common)
        self.limits = Limits.from_tables(s.max_velocity, s.max_acceleration, s.max_jerk)
        self.loaded_limits = self.scaled_limits(s.loaded_limit_scale)
        self.lift_limits = self.scaled_limits(s.lift_limit_scale)
        self.creep_limits = self.scaled_limits(s.lift_limit_scale * s.creep_limit_scale)
        self.home_joints = as_vector(s.home)
        self.shaper = Shaper.for_pendulum(s.swing_shaper, s.swing_period_s, s.swing_damping)
        self.loaded_shaper = Shaper.for_pendulum(s.swing_shaper, s.swing_period_loaded_s, s.swing_damping_loaded)
        self.lower_shaper = Shaper.for_pendulum(s.lower_shaper, s.swing_period_loaded_s, s.swing_damping_loaded)

    def scaled_limits(self, k: float) -> Limits:
        s = self.settings
        return Limits.from_tables(
            {j: k * v for j, v in s.max_velocity.items()}, {j: k * v for j, v in s.max_acceleration.items()},
            {j: k * k * v for j, v in s.max_jerk.items()})

    # --- geometry helpers
    def centre(self, q) -> np.ndarray:
        """Grasp centre (where a held log's axis sits) for actuated joints q, grapple plumb."""
        return self.crane.grapple_centre(dict(zip(JOINTS, map(float, q))))

    def ik(self, point, yaw: float, rotator_hint: float, what: str, clearance: float = GROUND_CLEARANCE,
           directed: bool = False) -> np.ndarray:
        try:
            return as_vector(solve_grasp_ik(point, yaw, rotator_hint, clearance=clearance,
                                            directed=directed).actuated())
        except UnreachableError as exc:
            p = ", ".join(f"{c:.2f}" for c in point)
            raise RefusedError(f"{what} ({p}) unreachable: {exc}") from None

    def highest(self, xy, top: float, bottom: float, yaw: float, rotator_hint: float, what: str) -> np.ndarray:
        """IK for the grasp centre above `xy` at height `top`, or as high below it as the crane
        reaches, down to `bottom` (near the base the boom cannot fold a high point in)."""
        heights = np.arange(top, bottom - 1e-9, -0.1) if top > bottom else np.array([top])
        for h in heights:
            try:
                return as_vector(solve_grasp_ik((xy[0], xy[1], float(h)), yaw, rotator_hint).actuated())
            except UnreachableError:
                continue
        return self.ik((xy[0], xy[1], top), yaw, rotator_hint, what)   # refused with the reason

    def vertical(self, qa, qb, depth: int = 0) -> list[np.ndarray]:
        """Joint waypoints after qa up to qb whose grasp centre stays on the straight line."""
        mid = 0.5 * (qa + qb)
        target = 0.5 * (self.centre(qa) + self.centre(qb))
        if depth >= 4 or np.linalg.norm(self.centre(mid) - target) <= self.settings.straight_line_tolerance_m:
            return [qb]
        yaw = grapple_yaw(dict(zip(JOINTS, qa)))
        qm = self.ik(target, yaw, qa[4], "straight-line waypoint")
        return self.vertical(qa, qm, depth + 1) + self.vertical(qm, qb, depth + 1)

    def timed(self, waypoints, loaded: bool = False, limits: Limits | None = None) -> TimedPath:
        # the press, creep and lift keep their gentle jerk-limited profiles: their pace is the point
        gentle = limits is not None
        limits = limits or (self.loaded_limits if loaded else self.limits)
        try:
            if self.settings.parameterisation == "toppra" and not gentle:
                model = self.loaded if loaded else self.free
                return time_path_optimal(np.asarray(waypoints), limits, model.is_valid)
            return time_path(np.asarray(waypoints), limits)
        except TimingError as exc:
            raise RefusedError(f"cannot time the path: {exc}") from None

    def rise_clear(self, start, model: CollisionModel, what: str) -> list[np.ndarray]:
        """Waypoints after `start` straight up to the first pose `model` accepts: at lift_height_m
        (or the start's height, or as high as the crane reaches there), else higher in RISE_STEP_M
        steps as far as the crane reaches. A
        load lifted beside the bunk can be within the margin of its load space at lift height."""
        c = self.centre(start)
        yaw = grapple_yaw(dict(zip(JOINTS, start)))
        height = max(c[2], self.settings.lift_height_m)
        # far out the crane may not reach lift height: as high as it does there
        risen = self.highest((c[0], c[1]), height, c[2], yaw, start[4], "rise before " + what)
        height = float(self.centre(risen)[2])
        while not model.is_valid(risen):
            height += RISE_STEP_M
            try:
                risen = as_vector(solve_grasp_ik((c[0], c[1], height), yaw, risen[4]).actuated())
            except UnreachableError:
                if (inward := self.rise_inward(start, model)) is not None:
                    return self.vertical(start, inward)
                raise RefusedError(f"{what}: start is in collision: {'; '.join(model.violations(start))}; "
                                   f"no pose straight above it is clear up to {height - RISE_STEP_M:.2f} m"
                                   ) from None
        return self.vertical(start, risen)

    def rise_inward(self, start, model: CollisionModel) -> np.ndarray | None:
        """Far out, stretched over the bunk, the boom can be too low to clear it and cannot rise
        there (yard seed 217: a log lifted 6.7 m out left the boom 3 cm over a stake, and every
        motion was refused): the first clear pose as high as the crane reaches, drawn in towards
        the slew axis RISE_STEP_M at a time (up to INWARD_MAX_M); None: none is clear."""
        c = self.centre(start)
        yaw = grapple_yaw(dict(zip(JOINTS, start)))
        axis = np.array([desc.DH_TABLE[0].a, 0.0])
        radial = c[:2] - axis
        inward = -radial / max(float(np.linalg.norm(radial)), 1e-9)
        top = max(c[2], self.settings.lift_height_m)
        for pull in np.arange(RISE_STEP_M, INWARD_MAX_M + 1e-9, RISE_STEP_M):
            xy = c[:2] + pull * inward
            try:
                pose = self.highest(xy, top, c[2], yaw, start[4], "inward rise")
            except RefusedError:
                continue
            if model.is_valid(pose):
                return pose
        return None

    def free_path(self, start, goal, model: CollisionModel, what: str) -> TimedPath:
        """Planned path start -> goal; a start in collision (near the ground, a load beside the
        bunk) first rises straight up until it is clear."""
        s = self.settings
        lead = [start] + (self.rise_clear(start, model, what) if not model.is_valid(start) else [])
        try:
            rest = plan_path(model, lead[-1], goal, planner=s.planner, time_s=s.planning_time_s,
                             resolution=s.edge_resolution)
        except PlanningError as exc:
            raise RefusedError(f"{what}: {exc}") from None
        loaded = model is self.loaded
        path = self.timed(lead + list(rest[1:]), loaded=loaded)
        return shaped(path, self.loaded_shaper if loaded else self.shaper, model.is_valid)

    # --- requests
    def grasp(self, current, point, yaw: float) -> list[Step]:
        s = self.settings
        current = np.asarray(current, float)
        x, y, z = (float(c) for c in point)
        if not all(math.isfinite(v) for v in (x, y, z, yaw)):
            raise RefusedError(f"grasp target is not finite: ({x}, {y}, {z}), yaw {yaw}")
        at = self.ik((x, y, z - s.grasp_sink_m), yaw, current[4], "grasp point", tip_clearance(z, s))
        above = self.highest((x, y), z + s.approach_height_m, z + s.min_rise_m, yaw, at[4],
                             "above-target point")
        lifted = self.highest((x, y), max(z + s.approach_height_m, s.lift_height_m), z + s.min_rise_m,
                              yaw, at[4], "lift point")
        if not self.free.is_valid(above):
            raise RefusedError("above-target pose in collision: " + "; ".join(self.free.violations(above)))
        closed, press = at, []
        if s.press_m > 0 and z <= s.press_below_top_m:   # the tips down beside a thin ground log
            closed = self.ik((x, y, float(self.centre(at)[2]) - s.press_m), yaw, at[4], "press point",
                             tip_clearance(z, s) - s.press_m)
            press = [Step("press", self.timed([at] + self.vertical(at, closed), limits=self.creep_limits),
                          wait_s=s.press_wait_s, yielding=LOAD_TURNS)]
        crept, creep = closed, []
        if s.creep_m > 0:   # the slow first creep_m of the lift, the tongs still closing
            crept = self.ik((x, y, float(self.centre(closed)[2]) + s.creep_m), yaw, at[4], "creep point")
            creep = [Step("creep", self.timed([closed] + self.vertical(closed, crept), limits=self.creep_limits),
                          yielding=LOAD_TURNS)]
        return [
            *self.open_for_grasp(Step("above_target", self.free_path(current, above, self.free, "above target"),
                                      wait_s=s.settle_s)),
            Step("descend", self.timed([above] + self.vertical(above, at))),
            Step("close", grapple=CLOSE, wait_s=s.close_time_s),
            *press,
            *creep,
            Step("lift", self.timed([crept] + self.vertical(crept, lifted), limits=self.lift_limits),
                 wait_s=s.carry_settle_s, yielding=LOAD_TURNS),
        ]

    def open_for_grasp(self, approach: Step) -> list[Step]:
        """The approach with the tongs opened to `grasp_opening_cm` on the way: closed first (a
        known start), then opened for as long as that opening takes and held there. Fully open
        (146 cm) the tips land on a neighbouring log, which rolls the target away as they close."""
        s = self.settings
        if s.grasp_opening_cm <= 0:
            return [dataclasses.replace(approach, grapple=OPEN)]
        open_s = desc.GRAPPLE.angle_for_opening(s.grasp_opening_cm) / s.tong_speed_rad_s
        return [dataclasses.replace(approach, grapple=CLOSE),
                Step(approach.phase, grapple=OPEN, wait_s=open_s),
                Step(approach.phase, grapple=HOLD)]

    def unload(self, current, point=None, yaw: float = 0.0) -> list[Step]:
        """Transfer over the bunk and lower, the load still held: `point` is where the grasp
        centre stops for the tongs to open (base frame, m) with the tong hinge axis pointing along
        `yaw` (directed, not modulo pi); None or all
        zeros (the legacy request): the bed's centre at bunk_drop_height_m, along bunk_yaw. The
        load hangs there until a release. A load already held over the bed, at or above the point
        (a retry finds it there, 5 cm down at most) and no higher than the transfer (the
        coordinator looked where its logs hang and moves it along the bunk), goes straight there,
        without rising to the transfer height again."""
        s = self.settings
        b = desc.BUNK
        current = np.asarray(current, float)
        over_z = b.bed_height + s.bunk_transfer_height_m
        if point is None or not any(point):
            (x, y), z, yaw = b.centre, b.bed_height + s.bunk_drop_height_m, s.bunk_yaw
        else:
            x, y, z = (float(c) for c in point)
            if not all(math.isfinite(v) for v in (x, y, z, yaw)):
                raise RefusedError(f"unload point is not finite: ({x}, {y}, {z}), yaw {yaw}")
            if problem := bed_problem((x, y, z)):
                raise RefusedError(problem)
            # high enough for the load to pass above the stakes and the logs already loaded
            over_z = max(over_z, z + s.drop_approach_m)
        # the hinge axis points along yaw itself: the coordinator places a load held off its centre
        here = self.centre(current)
        if point is not None and any(point) and not bed_problem(tuple(here)) and z - 0.05 <= here[2] <= over_z + 1e-6:
            drop = self.ik((x, y, z), yaw, current[4], "bunk drop point", directed=True)
            return [self.lower(current, drop)]
        over = self.ik((x, y, over_z), yaw, current[4], "over the bunk", directed=True)
        drop = self.ik((x, y, z), yaw, over[4], "bunk drop point", directed=True)
        return [
            Step("transfer", self.free_path(current, over, self.loaded, "transfer"), wait_s=s.carry_settle_s),
            self.lower(over, drop),
        ]

    def lower(self, start, drop) -> Step:
        """Down the straight line to the drop point, shaped for the loaded pendulum (lower_shaper)
        so the load hangs still when the tongs open. Not collision-checked: it goes into the
        bunk's load space on purpose."""
        return Step("lower", shaped(self.timed([start] + self.vertical(start, drop), loaded=True), self.lower_shaper))

    def release(self, current, return_slew: float = math.nan) -> list[Step]:
        """Open the tongs where they are (over the bunk after an unload, or over the pile after a
        miss), rise clear of the stakes and the load, and go home, or to the look pose at
        `return_slew` when finite."""
        s = self.settings
        b = desc.BUNK
        current = np.asarray(current, float)
        x, y, z = self.centre(current)
        # up clear of the stakes and the load; opened over a pile after a miss, far out where the
        # crane does not reach that high, as high as it does
        over_z = max(b.bed_height + s.bunk_transfer_height_m, z + s.drop_approach_m)
        try:
            over = self.highest((x, y), over_z, z, grapple_yaw(dict(zip(JOINTS, current))), current[4],
                                "rise after opening")
        except RefusedError:
            # at the edge of reach a pose that sags a hair outward has no point straight above it
            # in reach (yard seed 1027: 6.6 m out after a miss, the release was refused and the
            # tongs stayed shut): over a pile, open where it is and go; over the bunk, rise or refuse
            if not bed_problem((x, y, max(z, b.bed_height))):
                raise
            over = None
        rise = [] if over is None else [Step("return", self.timed([current] + self.vertical(current, over)))]
        goal = self.look_pose(return_slew) if math.isfinite(return_slew) else self.home_joints
        return [Step("open", grapple=OPEN, wait_s=s.open_time_s), *rise,
                Step("return", self.free_path(current if over is None else over, goal, self.free, "return"))]

    def look_pose(self, slew: float) -> np.ndarray:
        goal = self.home_joints.copy()
        goal[JOINTS.index("slew")] = desc.clamp_to_limits("slew", slew)
        return goal

    def face(self, current, turn: float = 0.0) -> list[Step]:
        """Turn the held load where it hangs so that the tongs' opening faces the crane camera
        (the hinge axis along the line of sight, and `turn` rad past it for a second view), for
        the counting service to see it side-on as Table 5.2 counts. Done over the pile: a log that
        slips out falls back where it came from."""
        if not math.isfinite(turn):
            raise RefusedError(f"face turn is not finite: {turn}")
        s = self.settings
        current = np.asarray(current, float)
        centre = self.centre(current)
        camera = self.crane.camera_pose({"slew": float(current[0])})[:3, 3]
        sight = math.atan2(centre[1] - camera[1], centre[0] - camera[0])
        facing = self.ik(centre, sight + turn, current[4], "count pose")
        return [Step("face", self.timed([current, facing], loaded=True), wait_s=s.carry_settle_s)]

    def look(self, current, slew: float) -> list[Step]:
        """The home pose turned to `slew` (clamped into Table 4.2), so the crane camera on the
        column sees another sector of the yard; the tongs keep whatever they are doing."""
        if not math.isfinite(slew):
            raise RefusedError(f"look slew is not finite: {slew}")
        return [Step("look", self.free_path(np.asarray(current, float), self.look_pose(slew), self.free, "look"))]

    def home(self, current) -> list[Step]:
        current = np.asarray(current, float)
        return [Step("return", self.free_path(current, self.home_joints, self.free, "return home"))]

    def plan(self, action: str, current, point=None, yaw: float = 0.0, return_slew: float = math.nan) -> list[Step]:
        # Encoders read a hair outside Table 4.2 at an end stop (PD overshoot): start from the
        # range, or ruckig's range check refuses the first waypoint.
        current = np.array([desc.clamp_to_limits(j, float(v)) for j, v in zip(JOINTS, current)])
        if action == "grasp":
            return self.grasp(current, point, yaw)
        if action == "unload":
            return self.unload(current, point, yaw)
        if action == "release":
            return self.release(current, return_slew)
        if action == "look":
            return self.look(current, yaw)
        if action == "face":
            return self.face(current, yaw)
        if action == "home":
            return self.home(current)
        raise RefusedError(f"unknown action {action!r} ({' | '.join(ACTIONS)})")
