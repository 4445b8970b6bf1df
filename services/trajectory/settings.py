"""[trajectory] settings."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from crane import description as desc


def _default_velocity() -> dict[str, float]:
    # 80 % of the drives' rated speeds, so PD tracking keeps up.
    return {j: 0.8 * desc.MAX_VELOCITY[j] for j in desc.ACTUATED_JOINTS}


def _default_acceleration() -> dict[str, float]:
    return {"slew": 0.4, "main_boom": 0.3, "outer_boom": 0.35, "telescope": 0.4, "rotator": 1.0}


def _default_jerk() -> dict[str, float]:
    # Low jerk keeps the passive grapple from swinging.
    return {"slew": 2.0, "main_boom": 1.6, "outer_boom": 2.0, "telescope": 2.0, "rotator": 6.0}


def _default_home() -> dict[str, float]:
    return dict(desc.HOME_JOINTS)


@dataclass(frozen=True)
class Settings:
    # Setpoint stream rate on the service clock, Hz (the CAN bridge holds after 200 ms of silence).
    control_rate_hz: float = 50.0
    # SCHED_FIFO priority of the service's threads (0 = normal scheduling; needs CAP_SYS_NICE, else
    # a warning). The setpoint stream must not starve on a busy host: the CAN bridge holds the
    # crane after setpoint_timeout_s without one, and every hold is an abrupt stop.
    realtime_priority: int = 0
    # How paths are timed: "ruckig" (jerk-limited, at rest at every waypoint) or "toppra"
    # (time-optimal under the velocity and acceleration limits along a spline through the
    # waypoints, no stop between them; checked against Table 4.2 and the collision model, and
    # the ruckig path where that fails). benchmarks/bench_motion.py compares the two.
    parameterisation: str = "ruckig"
    # Per-joint limits of the time parameterisation (rad or m, per s, s^2, s^3).
    max_velocity: dict[str, float] = field(default_factory=_default_velocity)
    max_acceleration: dict[str, float] = field(default_factory=_default_acceleration)
    max_jerk: dict[str, float] = field(default_factory=_default_jerk)
    # Where "home" and "return" go (actuated joints).
    home: dict[str, float] = field(default_factory=_default_home)
    # Above-target pose: the grasp centre this high above the grasp point, m.
    approach_height_m: float = 1.2
    # The grasp point is on the top surface of the logs (the grasp service reads it from the
    # virtual depth image); the grasp centre goes this far below it, to about a log's axis, m.
    # (crane.kinematics keeps the closing tongs off the ground whatever this is.)
    grasp_sink_m: float = 0.1
    # The closing tong tips sweep this far above the ground (min, max), m: at most
    # tip_below_axis_m below the axis of a log lying on the ground (motions.tip_clearance).
    # 0.06: in-process, single ground logs grasped 2 cm below their top (a perception error)
    # held 0 of 5 lateral offsets at 0.12 and 0.14 m diameter with 0.04, 5 of 5 with 0.06; the
    # tongs had stalled on the ground beside the log, then closed past it in the creep.
    tip_clearance_m: tuple[float, float] = (0.01, 0.04)
    tip_below_axis_m: float = 0.06
    # After the lift the grasp centre is at least this high above the ground, m.
    lift_height_m: float = 2.2
    # Where the crane cannot reach that high (near the base), the above-target and lift points
    # come down as far as this above the grasp point, m.
    min_rise_m: float = 0.7
    # Over the bunk: the grasp centre this high above the bed for the transfer, then lowered to
    # drop_height_m above the bed before opening, m.
    bunk_transfer_height_m: float = 2.4
    bunk_drop_height_m: float = 1.1
    # An unload at a requested drop point comes down to it from at least this far above it, m
    # (above the logs already loaded there).
    drop_approach_m: float = 0.6
    # Logs go into the bunk along its length (base x): grapple yaw there, rad.
    bunk_yaw: float = 0.0
    # Carrying a load (lift, transfer, drop) the limits are scaled by this: a friction grasp lets
    # a log slip under hard accelerations. (Replayed, 60 Table 4.4 loads carried into the bunk
    # lost more logs on the way at 0.3 (30) and 0.5 (21) than at 0.8 (12) or 1.0 (10): a log held
    # pitched creeps out of the tongs with the time it is held. Bullet's friction anchors stopped
    # the creep but threw 27 logs of the same scenes tens of metres: not used.)
    loaded_limit_scale: float = 0.8
    # The lift off the pile (and the creep before it, below) keeps the gentler scale: with the
    # lift at 0.8 too, Table 4.4 fell from 58 to 54 of 60 (logs slipped out as they came free).
    lift_limit_scale: float = 0.5
    # Tongs opened this far for a grasp, cm (0: fully, 146.2), timed open-loop at tong_speed_rad_s
    # (the CAN map has no tong encoder): enough for a 0.3 m log and the grasp's lateral error.
    grasp_opening_cm: float = 100.0
    tong_speed_rad_s: float = 1.0
    # Tongs: time to close / open fully (open-loop), s.
    close_time_s: float = 2.5
    # After closing, the grasp centre first creeps up this far, with the tongs still closing,
    # at creep_limit_scale of the lift's limits, m (0: lift at once). Tongs stopped half open on
    # the ground or a neighbouring log close under the target as the tips come free, where a
    # full-speed lift pulls them past it (the operator's float-up; no tong feedback needed).
    creep_m: float = 0.1
    # A thin log on the ground (its top below press_below_top_m): the closed tongs then press
    # the tips press_m lower, into the ground beside it, for press_wait_s, the tongs still
    # closing. The tongs reach such a log with their tips at its equator (the tips rise as they
    # close, and sweep_depth keeps them above the ground), pinch it there and drop it in the
    # carry: in-process, 0.10 m ground logs stayed in the bunk in 1 of 6 grasps, 6 of 6 pressed
    # 0.02 m (0.12-0.14 m: 6 of 6 either way).
    press_m: float = 0.02
    press_below_top_m: float = 0.16
    press_wait_s: float = 0.5
    creep_limit_scale: float = 0.15
    open_time_s: float = 2.0
    # Anti-sway: free-space moves (the approach above a target, the carry to the bunk, returns and
    # looks) input-shaped for the grapple's pendulum (timing.Shaper: "zv", "zvd" or "none"), with
    # its period (s) and damping ratio, empty and holding a log, measured in the plant with
    # `python -m sim.probe_swing`. Off: it halves the carry's swing but kept no more logs in the
    # tongs, for a period more per move (services/trajectory/README.md).
    swing_shaper: str = "none"
    # The unload's lower into the bunk, shaped for the loaded pendulum whatever swing_shaper is:
    # the tongs open as it ends, and a lower from the transfer height that stopped at its waypoints
    # left the load swinging 20-28 deg there (recorded yard seed 1027), the opened tongs swept a
    # log against a stake and carried it out as they rose. ZVD: on a linear pendulum hung from the
    # grasp centre (tests/test_trajectory_shaper.py) a lower of 1.9 m leaves 0.12 deg against
    # 1.67 unshaped, ZV 0.96 (the blend is of joints, not of the line), for 2.4 s more.
    lower_shaper: str = "zvd"
    swing_period_s: float = 1.7
    swing_damping: float = 0.3
    swing_period_loaded_s: float = 2.4
    swing_damping_loaded: float = 0.15
    # Wait at the above-target pose for the grapple's swing to settle, s.
    settle_s: float = 1.0
    # Wait after the lift and again over the bunk, before lowering, for the load to settle in the
    # tongs and stop swinging (a thin log lies loose in closed tongs and tips out if the crane
    # slews while it still rocks), s.
    carry_settle_s: float = 1.0
    # A phase ends when every measured joint is within this of its target (rad or m), or after
    # tracking_timeout_s (then the motion fails with the tracking error as the reason).
    tracking_tolerance: float = 0.05
    tracking_timeout_s: float = 8.0
    # Without fresh joint_states a motion request waits this long, then is refused, s (service
    # clock): a CAN bridge that just restarted is live before its encoders report. In simulation
    # the clock runs up to 4x real time while a restart takes seconds of wall time on a busy host
    # (5 s of sim time at speed 4 refused the retry after a bridge restart beside a CPU burner).
    joint_states_wait_s: float = 5.0
    # The motion's clock slows down as the measured joints lag the setpoint by more than
    # lag_slow and stops at lag_stop (rad or m), and stops while the CAN bridge reports a
    # holding fault, so a held crane resumes where it stopped; stalled longer than
    # tracking_timeout_s the motion fails. (Normal following lags by about the stack's
    # latency times the joint speed: 0.01-0.05.)
    lag_slow: float = 0.08
    lag_stop: float = 0.2
    # A tick advances the motion clock by at most this much (a starved process resumes where it
    # left off, it does not jump ahead), s.
    max_advance_s: float = 0.06
    # Vertical moves (descend, lift, drop) are joint-space lines refined until the grasp centre
    # stays within this of the straight line, m.
    straight_line_tolerance_m: float = 0.06
    # Collision model: clearance kept between crane links, the bunk and the ground, m.
    collision_margin_m: float = 0.10
    ground_clearance_m: float = 0.25
    # The load carried between lift and drop, modelled as a cylinder along the grapple yaw, m.
    carried_log_length_m: float = 3.6
    carried_log_diameter_m: float = 0.35
    # OMPL planner and its time budget per query, s.
    planner: Literal["rrtconnect", "rrtstar"] = "rrtconnect"
    planning_time_s: float = 1.0
    # Validity checks along a path edge every this fraction of the joint space extent.
    edge_resolution: float = 0.004

    def __post_init__(self):
        if self.parameterisation not in ("ruckig", "toppra"):
            raise ValueError(f"parameterisation must be 'ruckig' or 'toppra', got {self.parameterisation!r}")
        for name in ("max_velocity", "max_acceleration", "max_jerk", "home"):
            table = getattr(self, name)
            missing = [j for j in desc.ACTUATED_JOINTS if j not in table]
            unknown = [j for j in table if j not in desc.ACTUATED_JOINTS]
            if missing or unknown:
                raise ValueError(f"{name} needs exactly the joints {desc.ACTUATED_JOINTS} "
                                 f"(missing {missing}, unknown {unknown})")
        for name in ("max_velocity", "max_acceleration", "max_jerk"):
            bad = {j: v for j, v in getattr(self, name).items() if not v > 0}
            if bad:
                raise ValueError(f"{name} must be positive, got {bad}")
        for joint, value in self.home.items():
            lo, hi = desc.JOINT_LIMITS[joint]
            if not lo <= value <= hi:
                raise ValueError(f"home {joint} = {value} is outside Table 4.2 [{lo}, {hi}]")
        if not 0 <= self.realtime_priority <= 99:
            raise ValueError(f"realtime_priority must be 0 (normal scheduling) or 1..99, got {self.realtime_priority}")
        for name in ("tracking_timeout_s", "planning_time_s", "edge_resolution", "joint_states_wait_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if not self.control_rate_hz >= 10:
            raise ValueError(f"control_rate_hz must be at least 10 (the CAN bridge holds after "
                             f"200 ms), got {self.control_rate_hz}")
        if not 0 < self.loaded_limit_scale <= 1:
            raise ValueError(f"loaded_limit_scale must be in (0, 1], got {self.loaded_limit_scale}")
        if not 0 < self.lift_limit_scale <= 1:
            raise ValueError(f"lift_limit_scale must be in (0, 1], got {self.lift_limit_scale}")
        if not 0 < self.lag_slow < self.lag_stop:
            raise ValueError(f"need 0 < lag_slow < lag_stop, got {self.lag_slow}, {self.lag_stop}")
        if not self.max_advance_s >= 1.0 / self.control_rate_hz:
            raise ValueError(f"max_advance_s must be at least one control period, got {self.max_advance_s}")
        if not 0 < self.tracking_tolerance < 0.5:
            raise ValueError(f"tracking_tolerance must be in (0, 0.5), got {self.tracking_tolerance}")
        g = desc.GRAPPLE
        if not (self.grasp_opening_cm == 0 or 0 < self.grasp_opening_cm <= g.opening_max_cm):
            raise ValueError(f"grasp_opening_cm must be 0 (fully open) or in (0, {g.opening_max_cm}], "
                             f"got {self.grasp_opening_cm}")
        for name in ("swing_shaper", "lower_shaper"):
            if getattr(self, name) not in ("none", "zv", "zvd"):
                raise ValueError(f"{name} must be 'none', 'zv' or 'zvd', got {getattr(self, name)!r}")
        for period, damping in (("swing_period_s", "swing_damping"),
                                ("swing_period_loaded_s", "swing_damping_loaded")):
            if not getattr(self, period) > 0 or not 0 <= getattr(self, damping) < 1:
                raise ValueError(f"{period} must be positive and {damping} in [0, 1), got "
                                 f"{getattr(self, period)}, {getattr(self, damping)}")
        if self.drop_approach_m < 0:
            raise ValueError(f"drop_approach_m must not be negative, got {self.drop_approach_m}")
        if not 0 <= self.creep_m <= 0.5:
            raise ValueError(f"creep_m must be in [0, 0.5] m, got {self.creep_m}")
        if not 0 <= self.press_m <= 0.1:
            raise ValueError(f"press_m must be in [0, 0.1] m, got {self.press_m}")
        if self.press_wait_s < 0:
            raise ValueError(f"press_wait_s must not be negative, got {self.press_wait_s}")
        if not 0 < self.creep_limit_scale <= 1:
            raise ValueError(f"creep_limit_scale must be in (0, 1], got {self.creep_limit_scale}")
        if self.tong_speed_rad_s <= 0:
            raise ValueError(f"tong_speed_rad_s must be positive, got {self.tong_speed_rad_s}")
        lo, hi = self.tip_clearance_m
        if not 0 <= lo <= hi:
            raise ValueError(f"tip_clearance_m must be (min, max) with 0 <= min <= max, got {self.tip_clearance_m}")
