"""[coordinator] settings."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal


def _default_timeouts() -> dict[str, float]:
    # Service-clock seconds each step may wait before it is retried. The verify step's turn of the
    # load to the camera ("face") has its own: timed with the counting frames under verify's 10 s
    # (a turn of 2-4 s with its settle, then five frames ~0.7 s apart at 3x), 33 of 163 yard
    # verifies timed out; on the same 10 seeds, 11 timeouts before, 2 after.
    return {"home": 60.0, "look": 60.0, "perceive": 10.0, "cluster": 5.0, "render": 5.0, "grasp": 10.0,
            "execute": 90.0, "face": 30.0, "verify": 10.0, "unload": 120.0, "release": 90.0}


@dataclass(frozen=True)
class Settings:
    # Start loading as soon as the coordinator is up (false: wait for a "start" on cycle_control).
    autostart: bool = True
    # load: cycle until the area is clear; pick: one grasp and lift per "start", then hold
    # (the evaluation protocol of thesis 4.3).
    mode: Literal["load", "pick"] = "load"
    timeouts_s: dict[str, float] = field(default_factory=_default_timeouts)
    # Times a step is retried (request sent again) before the cycle is aborted.
    max_retries: int = 2
    # Consecutive aborted or empty-handed cycles after which loading stops (each target has its
    # own max_attempts_per_target; this ends a job that gets nowhere at all).
    max_failed_cycles: int = 12
    # Camera frames must be this much newer than the crane coming to rest, s.
    perceive_settle_s: float = 0.5
    # Consecutive empty perceptions that mean the area is clear.
    clear_confirmations: int = 2
    # Held-log check after the lift: the counting service's grapple_state, re-perceiving whether
    # the pile shrank, or none (assume one log).
    verify_source: Literal["grapple_state", "perception", "none"] = "grapple_state"
    # grapple_state with less count confidence than this is not trusted (wait for the next; at 0.5
    # a load held in a pile grasp timed the verification out: the median of several frames decides).
    min_count_confidence: float = 0.3
    # Re-perception: logs whose centroid is lower than this count as still on the ground, m, and
    # within this radius of the pile centre as still in the pile.
    ground_log_max_height_m: float = 0.8
    pile_radius_m: float = 2.5
    # Held-log count: the median of this many counting frames (after the lift, and again at the
    # count pose of the unload when the trajectory has one).
    verify_frames: int = 5
    # The counting network's top class means "this many or more": a larger count from the yard
    # map (logs gone from the pile) then corrects the inventory. Each grapple_state's
    # count_probabilities tell the top class (4 now); this is used before the first one.
    count_top_class: int = 4
    # Counts from this class up are read as "this many or more" too, below the top class: the
    # shipped network has seen few loads of 4 at the yard's verify pose and reads them as 3 at
    # 0.99 (three 4-log loads over two 20-yard runs, 639c4c2 and 03ce71c, counted 3 or 2; where
    # 3 was counted and more logs left the pile, the map's count was the truth each time).
    count_saturates_at: int = 3
    # The yard map's second opinion, as a sensor: the logs gone from a pile equal the load with
    # this probability, and are otherwise one off (either way) or, rarely, further. Fused with
    # the counting network's class probabilities (mean over the verify frames): the inventory
    # takes the likelier count. The map's count equals the load in 86 % of loads where it is not 0
    # (two 20-yard runs, 2c0ef35 on seeds 200-219 and 8868dc3 on 900-919), but mostly where the
    # network agrees: in the 40 loads where they disagreed the map was right in 8, the network in
    # 30. By the network's probability: below 0.7 the map was right 5 of 5, from 0.7 to 0.9 the
    # network 3 of 5 (the map 1), above 0.9 the network 26 of 30. At 0.5 the map's count wins
    # when the network is below about 0.7 (at 0.75 below about 0.87: seed 912 lost a right 2 read
    # at 0.82 to the map's 3).
    map_count_right: float = 0.5
    # A count whose mean class probability is below this is taken again, with the load turned
    # second_view_turn_rad about the vertical from facing the camera (0 turns it never): the two
    # views' probabilities multiplied decide. Every count at 0.97 or more was right (125 of 125,
    # seeds 900-919); below, 16 of 26, and the truth was the second class in each miss. On seeds
    # 1010-1029 (26513fc) 22 loads got a second view: the first alone was right in 11, both in 15.
    second_view_below: float = 0.97
    second_view_turn_rad: float = 0.35
    # A count of 0 with the tongs estimated open wider than this (median of the same frames), cm
    # on Table 5.1's scale (-72.8 closed): something holds them open, so the load is taken as one
    # log, not opened over the pile. Empty tongs read -58..-72 at the count pose; a held thin log
    # the network counted 0 read +8..+13 (yard seed 200). A log cradled under closed tongs reads
    # closed and is not caught.
    held_open_min_cm: float = -40.0
    # Yard map (services/coordinator/yard_map.py): the area scanned and kept, m from the slew
    # axis; bearing sectors, deg; the crane camera's useful range, m.
    yard_radius_m: tuple[float, float] = (2.4, 7.2)
    sector_deg: float = 15.0
    camera_range_m: float = 10.0
    # Look poses are tried every this many degrees of slew.
    look_step_deg: float = 10.0
    # A mapped log re-observed within this distance (m) is the same log; farther than moved_m it moved.
    map_match_m: float = 0.6
    map_moved_m: float = 0.3
    # Views that should have seen a mapped log and did not, before it leaves the map.
    map_miss_limit: int = 2
    # A target whose grasps failed this many times within attempt_radius_m is left in the yard.
    max_attempts_per_target: int = 2
    # A grasp the network rates below this (a yard run got 0.01, on the ground beside a log) is
    # replaced by one across the middle of the mapped log it aims at, as after a miss.
    min_grasp_quality: float = 0.2
    attempt_radius_m: float = 0.3
    # The lowest held log clears the bunk's load by this much when the tongs open, m. A load
    # dropped from higher bounces off the logs below it: in sim.probe_bunk_fill --pairs, two-log
    # loads lost 1 of 16 from 0.85 m and 0 of 47 from 0.35 m.
    bunk_drop_clearance_m: float = 0.35
    # Load mode: a grasp is slid along the log it closes on towards the log's middle (where it
    # hangs level) when it lies farther than balance_slide_min_m from it, as far as no other mapped
    # log lies over the log (within balance_clearance_m of touching it), m.
    balance_grasps: bool = True
    # Load mode: a pile that a full bunk would hide from every look pose (behind the bunk from the
    # column) is taken before the nearest one, while the crane camera still sees it after each
    # grasp. Taken last, the bunk's load hid it and grasps went by a stale map (yards 1034, 1035 and
    # 1042: 11 logs left behind the bunk after two misses each).
    hidden_piles_first: bool = True
    balance_slide_min_m: float = 0.15
    balance_clearance_m: float = 0.15
    # A load is placed by the centre of the log aimed at (its mapped centroid, when the tongs
    # closed within this angle of its axis), not by the grasp centre, and no nearer than this to
    # the bed's ends, m.
    load_axis_tolerance_rad: float = 0.35
    drop_end_margin_m: float = 0.3
    # The other mapped logs counted in a load are the ones along the tongs' axis nearest the grasp
    # centre, within this distance of it across the axis and in height, m; the load is centred
    # between the extreme ones.
    held_lateral_m: float = 0.45
    # Better: the logs perception fits in the tongs at the count pose (the load hangs still in the
    # crane camera's view), within held_lateral_m of the hinge axis and from held_below_m under
    # the grasp centre (a log caught by an end hangs pitched) to held_above_m over it (the tongs'
    # arms), m; the mapped logs only when none was seen.
    held_from_view: bool = True
    held_below_m: float = 1.3
    held_above_m: float = 0.15
    # A frame counts only if the log nearest the grasp centre lies within this of its height (the
    # log the tongs closed on; in loads of one log a phantom was fitted 0.5 m under it), m.
    held_centre_dz_m: float = 0.15
    # ... and only logs seen whole: at least this share of the target pile's median mapped length.
    held_min_length_share: float = 0.8
    # ... no farther than this from the log held best (the aimed one), m: a 2.5 m log centred
    # within 0.43 m of the 2.4 m bed's middle reaches both bolsters.
    held_window_m: float = 0.3
    # A load of at least place_min_logs logs (0: none) stops place_stage_m above its drop point,
    # where the crane camera sees it side-on over the bunk, for place_views frames (or what came
    # within place_look_s); when its logs' middle lies more than place_tolerance_m off the bed's,
    # it is moved along the bunk by the difference before it is lowered. At the count pose the
    # logs point at the camera, and their offsets along the tongs come from depth (yard seed
    # 1060: a pair seen 0.60 m off, truly 0.45; another lost one log in the carry and its other
    # went down 0.55 m off the middle, into the gap between the bolsters).
    place_min_logs: int = 2
    place_stage_m: float = 0.6
    place_views: int = 2
    place_look_s: float = 4.0
    place_tolerance_m: float = 0.1
    # ... the held logs taken up to this far over the grasp centre, the nearest anywhere in that
    # window (not held_centre_dz_m): a pair rides up in the tongs (yard seed 1054: 0.38 m over it,
    # and the look saw no held log in 7 of 13 loads with held_above_m's 0.15), m.
    place_above_m: float = 0.6
    # A log that appears after a load in ground seen empty before the load went over it counts as
    # fallen from it (it comes off the inventory): within fallen_corridor_m of the load's way from
    # the pile to the bunk and farther than fallen_pile_clearance_m from where it was grasped (the
    # pile's own logs roll when grasped), or within fallen_bunk_margin_m of the bunk, m. A log of
    # the pile, pushed or rolled by a grasp, came to rest 2.3 m (yard seed 1019) and 2.1 m (1020)
    # from it, where a mapped log went missing, and came off the inventory as fallen; no log fell
    # from a load in a carry in those 20 yards: 3 m, about a log's length and a roll.
    fallen_corridor_m: float = 1.2
    fallen_pile_clearance_m: float = 3.0
    fallen_bunk_margin_m: float = 1.5
    # Assumed log diameter for the bunk's fill when the map has none, m.
    bunk_log_diameter_m: float = 0.22
    # Inventory kept across restarts of the coordinator ("" = not kept).
    state_file: str = ""
    # The first request id (render and motion requests count up from it); 0: the wall clock's
    # milliseconds, so a restarted coordinator never reuses an old one. A process-replay case
    # sets its recording's, so that the recorded answers match its requests.
    first_request_id: int = 0

    def __post_init__(self):
        if self.count_saturates_at < 1:
            raise ValueError(f"count_saturates_at must be at least 1, got {self.count_saturates_at}")
        if not 0 < self.map_count_right < 1:
            raise ValueError(f"map_count_right must be in (0, 1), got {self.map_count_right}")
        if not (0 <= self.second_view_below <= 1 and abs(self.second_view_turn_rad) <= 1.0):
            raise ValueError(f"second_view_below must be in [0, 1] and second_view_turn_rad within +-1 rad, got "
                             f"{self.second_view_below}, {self.second_view_turn_rad}")
        if self.first_request_id < 0:
            raise ValueError(f"first_request_id must be 0 (from the wall clock) or positive, got {self.first_request_id}")
        missing = sorted(set(_default_timeouts()) - set(self.timeouts_s))
        if missing:
            raise ValueError(f"timeouts_s lacks {missing}")
        bad = {k: v for k, v in self.timeouts_s.items() if not v > 0}
        if bad:
            raise ValueError(f"timeouts_s must be positive, got {bad}")
        if self.max_retries < 0 or self.max_failed_cycles < 1 or self.clear_confirmations < 1:
            raise ValueError("max_retries >= 0, max_failed_cycles >= 1, clear_confirmations >= 1")
        if not -72.8 < self.held_open_min_cm < 146.2:
            raise ValueError(f"held_open_min_cm must lie within Table 5.1's opening range (-72.8, 146.2) cm, "
                             f"got {self.held_open_min_cm}")
        if self.verify_frames < 1 or self.max_attempts_per_target < 1 or self.map_miss_limit < 1:
            raise ValueError("verify_frames, max_attempts_per_target and map_miss_limit must be >= 1")
        lo, hi = self.yard_radius_m
        if not 0 < lo < hi or self.sector_deg <= 0 or self.look_step_deg <= 0 or self.camera_range_m <= 0:
            raise ValueError(f"yard_radius_m must be 0 < inner < outer (got {self.yard_radius_m}); "
                             "sector_deg, look_step_deg and camera_range_m positive")
        if not 0 < self.held_lateral_m <= 1.5:
            raise ValueError(f"held_lateral_m must be in (0, 1.5] m, got {self.held_lateral_m}")
        if not (0 < self.held_below_m <= 3.0 and 0 <= self.held_above_m <= 1.0 and 0 <= self.held_window_m <= 1.2
                and 0 < self.held_centre_dz_m <= 0.5 and 0 <= self.held_min_length_share <= 1):
            raise ValueError(f"held_below_m must be in (0, 3] m, held_above_m in [0, 1] m, held_window_m in [0, 1.2] m, "
                             f"held_centre_dz_m in (0, 0.5] m and held_min_length_share in [0, 1], got "
                             f"{self.held_below_m}, {self.held_above_m}, {self.held_window_m}, {self.held_centre_dz_m}, "
                             f"{self.held_min_length_share}")
        if not 0 <= self.load_axis_tolerance_rad <= math.pi / 2 or not 0 <= self.drop_end_margin_m < 1.2:
            raise ValueError("load_axis_tolerance_rad must be in [0, pi/2] and drop_end_margin_m in [0, 1.2) m, "
                             f"got {self.load_axis_tolerance_rad}, {self.drop_end_margin_m}")
        if (self.place_min_logs < 0 or self.place_views < 1 or not 0 < self.place_stage_m <= 1.5
                or self.place_look_s <= 0 or self.place_tolerance_m < 0 or not 0 < self.place_above_m <= 1.0):
            raise ValueError(f"place_min_logs must be >= 0, place_views >= 1, place_stage_m in (0, 1.5] m, "
                             f"place_look_s > 0, place_tolerance_m >= 0 and place_above_m in (0, 1] m, got "
                             f"{self.place_min_logs}, {self.place_views}, {self.place_stage_m}, {self.place_look_s}, "
                             f"{self.place_tolerance_m}, {self.place_above_m}")
        if self.balance_slide_min_m <= 0 or self.balance_clearance_m < 0:
            raise ValueError(f"balance_slide_min_m must be > 0 and balance_clearance_m >= 0, got "
                             f"{self.balance_slide_min_m}, {self.balance_clearance_m}")
        if min(self.fallen_corridor_m, self.fallen_pile_clearance_m, self.fallen_bunk_margin_m) < 0:
            raise ValueError("fallen_corridor_m, fallen_pile_clearance_m and fallen_bunk_margin_m must be >= 0")
        if not 0 <= self.min_grasp_quality <= 1:
            raise ValueError(f"min_grasp_quality must be in [0, 1], got {self.min_grasp_quality}")
