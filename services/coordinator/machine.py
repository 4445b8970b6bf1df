"""The loading cycle as an explicit state machine (pure: messages and times in, actions out).

Load mode clears the yard from one persistent yard map (yard_map.py):

    scan: look -> perceive -> look -> perceive ...   (views that together cover the reachable area)
    cycle: cluster -> render -> grasp -> execute -> verify -> unload -> release -> tally
           then look again at the sector just grasped, and the next cycle from the map

A target refused by the trajectory service (unreachable, in collision) or missed
`max_attempts_per_target` times is left in the yard with its reason, and the next pile is taken.
Loading ends "area clear" when every sector of the reachable area has been seen empty since it last
changed, "bunk full" when the next load has no room, or after `max_failed_cycles` failed cycles in
a row. Every step has a timeout; a step that times out, or whose service comes back after a
restart, is retried (its request sent again) up to `max_retries` times, then the cycle is aborted.

Pick mode (the thesis' evaluation protocol) maps one view from home and ends each cycle after the
lift, holding the load.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from crane import description as desc
from cameras.coverage import bearing_of, in_bunk_area
from crane.kinematics import grapple_yaw, plumb_grasp_centre, rotator_for, wrap_angle
from schemas import codec

from .bunk import fill_height, next_drop
from .held_load import load_centre, load_offset_seen, logs_in_tongs
from .settings import Settings
from .yard_map import FALLEN_AT_BUNK, LEANING_ON_BUNK, REACH_REASONS, UNDER_BUNK, YardMap, yaw_gap

WAITING_STATES = ("home", "look", "perceive", "cluster", "render", "grasp", "execute", "verify", "unload",
                  "release")
IDLE_STATES = ("idle", "done", "stopped")
MOTION_STATES = ("home", "look", "execute", "verify", "unload", "release")


@dataclass
class Event:
    """One loader_msgs/CycleEvent."""
    cycle: int
    from_state: str
    to_state: str
    kind: str          # transition | abort | retry | timeout | skip | check | done
    reason: str
    attempt: int


@dataclass
class RenderCommand:
    request_id: int
    cluster: Any       # loader_msgs/LogCluster


@dataclass
class MotionCommand:
    request_id: int
    action: str        # grasp | unload | release | look | face | home | stop
    grasp: Any = None  # loader_msgs/Grasp for action grasp
    point: tuple[float, float, float] = (0.0, 0.0, 0.0)   # unload: drop point
    yaw: float = 0.0   # unload: log direction at the drop; look: the slew angle
    return_slew: float = math.nan   # release: go on to the look pose at this slew (NaN: home)


@dataclass
class CycleCommandOut:
    command: str       # start | stop
    cycle: int


@dataclass
class MapUpdate:
    message: Any       # loader_msgs/YardMap


@dataclass
class Carry:
    """A tallied load, until every log it may have lost on the way is accounted for: a log that
    appears later in ground seen empty before, along its way from the pile to the bunk or beside
    the bunk, fell from it (and was counted with it)."""
    cycle: int
    start: tuple[float, float]    # where it was grasped, base frame
    end: tuple[float, float]      # where it was dropped
    counted: int                  # logs counted in it, not yet found fallen
    tallied_at: float


@dataclass
class Inventory:
    cycles: int = 0
    grasps_attempted: int = 0
    grasps_succeeded: int = 0
    logs_loaded: int = 0
    cycle_times: list[float] = field(default_factory=list)
    # Logs counted in the tongs and not yet tallied (kept so that a restarted coordinator unloads
    # them), and whether a grasp was under way (the tongs may hold an uncounted log).
    held_pending: int = 0
    grasping: bool = False
    # Where grasps failed, (failure, x, y) base frame m: kept so that a restarted coordinator does
    # not try a target again and again (the chaos run's seed 202 tried one 4 times over restarts).
    failed_grasps: list[tuple[int, float, float]] = field(default_factory=list)


def stamp_of(msg) -> float:
    return codec.seconds(msg.header.stamp)


def _polar_gap(xy, start, end, samples: int = 40) -> float:
    """Distance from `xy` to the way a load swings from `start` to `end` about the slew axis
    (radius and bearing changing together), m."""
    axis = desc.DH_TABLE[0].a
    r0, r1 = (math.hypot(p[0] - axis, p[1]) for p in (start, end))
    b0, b1 = bearing_of(np.array([start, end], float))
    t = np.linspace(0.0, 1.0, samples)
    r, b = r0 + (r1 - r0) * t, b0 + (b1 - b0) * t
    way = np.column_stack([axis + r * np.cos(b), r * np.sin(b)])
    return float(np.min(np.linalg.norm(way - np.asarray(xy, float)[:2], axis=1)))


def _moved(grasp, point, yaw: float):
    """`grasp` (loader_msgs/Grasp) aimed at `point` (base frame, m) along `yaw` instead."""
    return codec.msgtype("loader_msgs/msg/Grasp")(
        header=grasp.header, position=codec.msgtype("geometry_msgs/msg/Point")(
            x=float(point[0]), y=float(point[1]), z=float(point[2])),
        yaw=float(yaw), quality=float(grasp.quality), image_x=grasp.image_x, image_y=grasp.image_y,
        image_angle=grasp.image_angle, image_length=grasp.image_length,
        cluster_id=grasp.cluster_id, request_id=grasp.request_id)


def _segment_gap(xy, entry) -> float:
    """Horizontal distance from `xy` to a mapped log's axis, m."""
    u = np.array([math.cos(entry.log.yaw), math.sin(entry.log.yaw)])
    half = 0.5 * entry.log.length
    d = np.asarray(xy, float) - entry.xy
    t = float(np.clip(d @ u, -half, half))
    return float(np.linalg.norm(d - t * u))


def fused_count(probabilities, gone: int, map_right: float, least: int = 1) -> int:
    """The likelier load given the counting network's class probabilities (classes 0..top, the
    top one "top or more") and the map's count of logs gone from the pile, the map being right
    with probability `map_right`, one off (either way) with most of the rest. At least `least`:
    a load that went to the bunk held a log at the verify (a yard run recounted a 2-log load as
    0 when the map had not seen the pile change and the network was unsure)."""
    p = np.asarray(probabilities, float)
    top = len(p) - 1
    off = (1.0 - map_right) * 0.45
    far = (1.0 - map_right) * 0.1

    def likelihood(k: int) -> float:
        gap = 0 if k == top and gone >= top else abs(gone - k)
        return map_right if gap == 0 else off if gap == 1 else far
    least = min(max(least, 0), top)
    return least + int(np.argmax([p[k] * likelihood(k) for k in range(least, top + 1)]))


def _probabilities(p) -> str:
    return " ".join(f"{v:.2f}" for v in p)


def median_count(counts: list[int]) -> int:
    """The held count from several frames: the median, rounded down (a vote between two)."""
    return int(math.floor(float(np.median(counts)))) if counts else 0


class CycleMachine:
    def __init__(self, settings: Settings, inventory: Inventory | None = None, first_request_id: int = 1,
                 yard_map: YardMap | None = None):
        self.settings = settings
        self.count_top = settings.count_top_class    # until a grapple_state shows its classes
        self.inventory = inventory or Inventory()
        # an inventory kept across a restart: whatever the tongs hold is dealt with first
        self.resumed = inventory is not None
        self.map = yard_map or YardMap.from_settings(settings)
        self.state = "idle"
        self.cycle = self.inventory.cycles
        self.attempt = 0
        self.entered = 0.0
        self.cycle_start: float | None = None   # a cycle runs from the look after the last load
        self.failed_cycles = 0
        self.empty_perceptions = 0
        self.request_id = first_request_id - 1
        self.paused_state = ""
        self.slew = 0.0             # measured slew (joint_states), for the view a frame was taken from
        self.rotator = 0.0          # measured rotator: which way the tongs' hinge axis points
        # the mapped logs in the tongs: their centres from the grasp centre along the hinge axis, m
        # (the one aimed at first); the load's, for its place in the bunk, from those held
        self.held_offsets: list[float] = []
        self.held_views: list[list[float]] = []   # and as perception saw them at the count pose, per frame
        self.joints: dict[str, float] | None = None   # the latest measured joints (encoders)
        self.load_offset = 0.0
        # an unload in steps (Settings.place_min_logs): "stage" on the way to the look point over
        # the bunk, "look" collecting where perception sees the held logs there, "drop" lowering
        self.place = ""
        self.place_views: list[list[float]] = []
        self.place_from = math.inf          # frames stamped from then on are looked at
        self.place_drop: tuple | None = None   # (drop point, hinge yaw, x of the load's planned middle)
        self.carries: list[Carry] = []      # loads whose fallen logs would still be noticed
        self.fallen_pending: dict[int, Carry] = {}   # new map entries that seem to have fallen, unconfirmed
        self.grasp_sent_at = math.inf       # when the latest grasp motion was sent (it may push logs)
        self.bridge_back_at = -math.inf     # when the CAN bridge last came back (restarted)
        self.dropped_at = (0.0, 0.0)        # where the last unload was sent
        self.looks: list[float] = []    # slews still to look from before the next decision
        self.look_slew = 0.0
        self.looks_refused = 0      # look motions refused in a row
        self.revisit: tuple[float, float] | None = None   # xy of a grasp whose sector must be seen again
        self.failed_spots = self.inventory.failed_grasps   # (failure, x, y): where grasps failed
        self.failed_targets: dict[int, int] = {}     # failed grasps per mapped log aimed at
        self.swept = False                  # the last sweep before "area clear" is done
        self.bunk_looks = 0                 # looks again at logs seen once under the bunk, before the finish
        self.map_stamp = -math.inf
        self.target = None          # LogCluster being loaded
        self.grasp = None           # Grasp being executed
        self.asked = None           # the grasp service's Grasp when the map's replaced it
        self.held = 0
        self.miss = ""              # set while the tongs open after a miss: the reason
        self.counts: list[int] = []         # counting frames of the load, facing the camera
        self.openings: list[float] = []     # and the tongs' opening in the same frames, cm
        self.probabilities: list = []       # and the network's class probabilities in them
        self.held_probabilities = None      # their mean, for the load held (None: no network's)
        self.first_view = None              # the mean of the first view's, when a second is taken
        self.loaded_diameters: list[float] = []   # a diameter per log tallied (its pile's median)
        self.counting_from = math.inf       # frames stamped from then on count (the load faces the camera)
        self.last_load: tuple | None = None   # (pile ids, counted, class probabilities) to check on the next view
        self.finish_reason = ""
        self._out: list = []

    # --- bookkeeping -------------------------------------------------------------------------
    def _emit(self, kind: str, to: str, reason: str) -> None:
        self._out.append(Event(self.cycle, self.state, to, kind, reason, self.attempt))

    def _flush(self) -> list:
        out, self._out = self._out, []
        return out

    def _next_id(self) -> int:
        self.request_id += 1
        return self.request_id

    def _go(self, to: str, now: float, reason: str, kind: str = "transition") -> None:
        self._emit(kind, to, reason)
        self.state, self.entered, self.attempt = to, now, 0
        self._enter(now)

    def _enter(self, now: float) -> None:
        s = self.state
        if s == "home":
            self._out.append(MotionCommand(self._next_id(), "home"))
        elif s == "look":
            self._out.append(MotionCommand(self._next_id(), "look", yaw=self.look_slew))
        elif s == "cluster":
            # clustering answers each map (a restarted clustering service too, on a retry)
            self._publish_map(now)
        elif s == "render" or (s == "grasp" and self.attempt > 0):
            # a grasp retry renders again: the grasp service answers each render afresh
            self._out.append(RenderCommand(self._next_id(), self.target))
        elif s == "execute":
            if self.attempt == 0:
                self.inventory.grasps_attempted += 1
                self.inventory.grasping = self.settings.mode == "load"
                self._out.append(self.inventory)
            self.grasp_sent_at = now
            self._out.append(MotionCommand(self._next_id(), "grasp", self.grasp))
        elif s == "unload":
            drop = self._drop()
            point, yaw = self._placed(drop)
            self.dropped_at = (point[0], point[1])
            self.place_drop = (point, yaw, drop.point[0])
            self.place = "stage" if 0 < self.settings.place_min_logs <= self.held else "drop"
            if self.place == "stage":
                point = (point[0], point[1], point[2] + self.settings.place_stage_m)
            self._out.append(MotionCommand(self._next_id(), "unload", point=point, yaw=yaw))
        elif s == "release":
            # from the bunk straight to where the next look sees the pile just grasped
            back = (self.map.look_for_sector(self.map.sectors.of((self.grasp.position.x, self.grasp.position.y)),
                                             self.slew) if self.grasp is not None
                    else self.looks[0] if self.looks else math.nan)
            self._out.append(MotionCommand(self._next_id(), "release", return_slew=back))
        elif s == "verify":
            self.counts, self.openings, self.probabilities, self.counting_from = [], [], [], math.inf
            self.held_probabilities = self.first_view = None
            if self.settings.verify_source == "none":
                self.held = 1
                self._go("unload", now, "verification off: one log assumed")
            elif self.settings.verify_source == "grapple_state":
                self._out.append(MotionCommand(self._next_id(), "face"))
            else:
                self.counting_from = now

    def _new_cycle(self, now: float) -> None:
        self.cycle += 1
        if self.cycle_start is None:
            self.cycle_start = now
        self.target = self.grasp = None
        self.held, self.miss = 0, ""
        self._out.append(CycleCommandOut("start", self.cycle))

    def _retry(self, now: float, reason: str) -> None:
        if self.attempt >= self.settings.max_retries:
            self._abort(now, f"{self.state}: {reason} (after {self.attempt} retries)")
            return
        self.attempt += 1
        self._emit("retry", self.state, reason)
        self.entered = now
        self._enter(now)

    def _abort(self, now: float, reason: str) -> None:
        """End this cycle unsuccessfully: decide afresh from the map, or finish."""
        inv = self.inventory
        if inv.held_pending or inv.grasping:
            inv.held_pending, inv.grasping = 0, False
            self._out.append(inv)
        self.failed_cycles += 1
        if self.failed_cycles >= self.settings.max_failed_cycles:
            self._emit("abort", "done", reason)
            self._finish(now, f"giving up after {self.failed_cycles} failed cycles: {reason}")
        elif self.settings.mode == "pick":
            self._emit("abort", "done", reason)
            self._finish(now, f"pick failed: {reason}")
        else:
            if self.grasp is not None:    # a grasp failed: count it, and see the pile again
                self._attempt_failed()
                self.revisit = (self.grasp.position.x, self.grasp.position.y)
            self._emit("abort", "decide", reason)
            self._decide(now)

    def _attempt_failed(self) -> None:
        """Every failed grasp counts where it was aimed (a log re-observed after a miss may come
        back as a new map entry), where the grasp service had aimed when the map's grasp replaced
        its answer, and at the mapped log: a target with max_attempts_per_target failures is left."""
        attempt = len({k for k, _, _ in self.failed_spots})
        for g in (self.grasp, self.asked):
            if g is not None:
                self.failed_spots.append((attempt, float(g.position.x), float(g.position.y)))
        self._out.append(self.inventory)   # saved: a restart keeps them
        entry = self._target_entry()
        if entry is not None:
            self.failed_targets[entry.id] = self.failed_targets.get(entry.id, 0) + 1
        self._leave_if_tried(entry, self.grasp)

    def _failures_at(self, grasp, entry=None) -> int:
        """Failed grasps at this spot, or at the mapped log it aims at, whichever is more."""
        r = self.settings.attempt_radius_m
        near = len({k for k, x, y in self.failed_spots
                    if math.hypot(x - grasp.position.x, y - grasp.position.y) <= r})
        return max(near, self.failed_targets.get(entry.id, 0) if entry is not None else 0)

    def _leave_if_tried(self, entry, grasp) -> bool:
        n = self._failures_at(grasp, entry)
        if entry is None or n < self.settings.max_attempts_per_target:
            return False
        self.map.leave(entry, f"missed {n} times (held nothing, or was not verified)")
        return True

    def _finish(self, now: float, reason: str, to: str = "done") -> None:
        self._emit("done", to, reason)
        self.finish_reason = reason
        self.state, self.entered, self.attempt = to, now, 0
        self._out.append(CycleCommandOut("stop", self.cycle))

    # --- the yard map ----------------------------------------------------------------------------
    def _publish_map(self, now: float) -> None:
        self.map_stamp = now
        self._out.append(MapUpdate(self.map.message(now)))

    def _look(self, now: float, slew: float, reason: str) -> None:
        self.look_slew = slew
        self._go("look", now, reason)

    def _decide(self, now: float) -> None:
        """The next step from the map: see a changed sector again, take the next pile, look
        where the map is stale, or finish."""
        m = self.map
        if self.looks:
            self._look(now, self.looks.pop(0), "scanning the yard")
            return
        if self.revisit is not None:
            xy, self.revisit = self.revisit, None
            self.cycle_start = now if self.cycle_start is None else self.cycle_start
            self._look(now, m.look_for_sector(m.sectors.of(xy), self.slew), "looking again where the crane grasped")
            return
        if m.targets():
            self.swept = False
            self._new_cycle(now)
            self._go("cluster", now, f"{len(m.targets())} logs to load in the yard map")
            return
        stale = m.stale_sectors()
        if stale.any():
            self._look(now, m.look_for_stale(self.slew), f"{int(stale.sum())} sectors not seen since they changed")
            return
        if not self.swept:   # a log dropped in a carry lands unannounced: sweep the yard once more
            self.swept = True
            m.sectors.changed[:] = now
            self._emit("transition", "decide", "nothing left to load: a last sweep of the whole yard")
            self._decide(now)
            return
        unsure = [e for eid in self.fallen_pending if (e := m.entries.get(eid)) and e.left_reason == UNDER_BUNK]
        if unsure and self.bunk_looks < self.settings.map_miss_limit:
            self.bunk_looks += 1
            self._look(now, m.look_for_sector(m.sectors.of(unsure[0].xy), self.slew),
                       f"log {unsure[0].id} seen once under the bunk: looking again before it comes off the inventory")
            return
        for e in unsure:     # not seen again, nor missed where the camera looked: only a load puts a log there
            self._fell(e.id, "under the bunk, seen once")
        self._publish_map(now)
        left = m.left_report()
        within = [e for e in m.left() if not e.left_reason.startswith(REACH_REASONS)]
        moved = [e for e in m.left() if e.put_out_of_reach]
        listing = f"; {len(left)} logs left: " + "; ".join(left) if left else ""
        unseen = m.grasps_unseen_since()
        if within or moved or unseen:   # logs it could reach but not load (missed, refused), or put out of reach
            what = "; ".join(part for part in (
                f"{len(within)} log(s) within reach left that the crane could not load" if within else "",
                f"{len(moved)} log(s) moved out of reach by the crane" if moved else "",
                f"the ground of {len(unseen)} grasp(s) behind the loaded bunk unseen since (at "
                + ", ".join(f"({x:.1f}, {y:.1f})" for x, y in unseen) + ")" if unseen else "") if part)
            self._finish(now, f"yard done, not clear: {what}; every {'other ' if unseen else ''}sector seen "
                              f"since it last changed" + listing)
        else:
            self._finish(now, "area clear: every sector seen empty since it last changed" + listing)

    def _observe(self, msg, now: float) -> None:
        first_new, seen_before = self.map.next_id, self.map.seen_times()
        self.map.set_bunk_load(self._bunk_top())
        notes = self.map.observe(msg, self.slew, now)
        if notes:
            self._emit("transition", self.state, "map: " + "; ".join(notes[:6])
                       + (f" (+{len(notes) - 6} more)" if len(notes) > 6 else ""))
        self._check_last_load()
        self._find_fallen([e for e in self.map.entries.values() if e.id >= first_new], seen_before)
        self._publish_map(now)

    def _find_fallen(self, new_entries, seen_before) -> None:
        """New logs that fell from a tallied load come off the inventory (they were counted with
        it; picked up again, they are counted again) once confirmed: seen a second time, or
        grasped. A log seen once at the edge of a view can be a phantom (a partial view of a log
        mapped elsewhere) that the next view does not find. A log leaning on the bunk comes off at
        once (nothing else puts one there, and later loads hide it: yard seed 200 lost one from
        view and kept it on the inventory); one under the bunk only when seen again, as two such
        were phantoms of a load still settling (yard seeds 210 and 612), or, not seen again, when
        the finish's looks there did not find it gone (`_decide`)."""
        for e in new_entries:
            if e.left_reason.startswith(REACH_REASONS) and (self._put_there_by_a_grasp(e.xy, seen_before)
                                                              or self._on_a_load_way(e.xy)):
                e.moved_out = True
            at_bunk = e.left_reason in FALLEN_AT_BUNK
            carry = self._fallen_from(e.xy, seen_before, at_bunk)
            if carry is not None:
                self.fallen_pending[e.id] = carry
                if e.left_reason == LEANING_ON_BUNK:    # nothing but a load puts a log there
                    self._fell(e.id, FALLEN_AT_BUNK[e.left_reason])
        for eid, carry in list(self.fallen_pending.items()):
            entry = self.map.entries.get(eid)
            if entry is None:
                del self.fallen_pending[eid]      # gone again: not a log
            elif entry.seen >= 2:
                at_bunk = FALLEN_AT_BUNK.get(entry.left_reason)
                self._fell(eid, f"{at_bunk}, seen again" if at_bunk else "seen again")

    def _put_there_by_a_grasp(self, xy, seen_before) -> bool:
        """A new log where the ground had been seen before the latest grasp, and where no mapped
        log went missing: the crane dropped or pushed it there. Only inside the area's grid (its
        0.25 m step): the ground just past the area's edge is not known to have been seen."""
        last_seen = self.map.last_seen(xy, seen_before, within=0.25)
        return (math.isfinite(last_seen) and last_seen < self.grasp_sent_at
                and not self.map.was_mapped_near(xy))

    def _on_a_load_way(self, xy) -> bool:
        """Within fallen_pile_clearance_m of a grasp (where the logs roll) or fallen_corridor_m of
        the way a load swung from there to the bunk, where no log was mapped: the crane put it
        there. For ground past the area grid's edge, which `_put_there_by_a_grasp` cannot judge
        (yard seed 1003: a log dropped in a carry from a pile at the end of the slewing range lay
        past it, and the job said "area clear" over it). A log that lay there unseen from the
        start is taken for the crane's too: the job then says "not clear" over a clear yard."""
        if self.map.was_mapped_near(xy):
            return False
        s = self.settings
        return self._near_a_grasped_pile(xy) or any(
            _polar_gap(xy, c.start, c.end) <= s.fallen_corridor_m for c in self.carries)

    def _fell(self, eid: int, confirmed: str) -> None:
        carry = self.fallen_pending.pop(eid)
        carry.counted -= 1
        entry = self.map.entries.get(eid)
        where = f" at ({entry.xy[0]:.2f}, {entry.xy[1]:.2f})" if entry is not None else ""
        self._correct(-1, f"log {eid}{where} fell from the load of cycle {carry.cycle} ({confirmed})")
        self.carries = [c for c in self.carries if c.counted > 0]

    def _fallen_from(self, xy, seen_before, at_bunk: bool = False) -> Carry | None:
        """The latest load that a new log at `xy` fell from: ground seen empty before that load
        went over it and not since (`seen_before`: YardMap.seen_times before this view), on its
        way from the pile (clear of the pile, whose own logs roll when grasped) to the bunk, or
        beside the bunk, or under it or leaning on it (`at_bunk`: nothing else puts a log there); None: a log
        found, not lost (ground never seen may hold logs that lay there from the start)."""
        s = self.settings
        xy = np.asarray(xy, float)
        if self.map.was_mapped_near(xy):
            return None               # a log mapped there before, lost from view and seen again
        beside_bunk = bool(in_bunk_area(np.array([[*xy, 0.0]]), s.fallen_bunk_margin_m)[0])
        if not at_bunk and self._near_a_grasped_pile(xy):
            return None     # beside the bunk too: yard seed 910 had a pile 1.2 m off its corner
        last_seen = self.map.last_seen(xy, seen_before)
        for carry in reversed(self.carries):
            pending = sum(1 for c in self.fallen_pending.values() if c is carry)
            if carry.counted - pending <= 0:
                continue
            seen_empty = at_bunk or (math.isfinite(last_seen) and last_seen < carry.tallied_at)
            if seen_empty and beside_bunk:
                return carry          # off the bunk
            if seen_empty and _polar_gap(xy, carry.start, carry.end) <= s.fallen_corridor_m:
                return carry
        return None

    def _near_a_grasped_pile(self, xy) -> bool:
        """Within fallen_pile_clearance_m of a grasp: the latest one or where a tallied load came
        from. A pile's own logs roll when grasped; one that rolls onto ground seen empty is not a
        load's (yard seed 900: a log rolled off the pile just grasped, onto the way an earlier load
        from another pile had slewed over it, and came off the inventory as fallen from that load)."""
        spots = [c.start for c in self.carries]
        if self.grasp is not None:
            spots.append((self.grasp.position.x, self.grasp.position.y))
        return any(float(np.linalg.norm(np.asarray(xy, float)[:2] - np.asarray(spot, float)))
                   < self.settings.fallen_pile_clearance_m for spot in spots)

    def _check_last_load(self) -> None:
        """Perception's second opinion of the last load: logs of its pile gone from the map."""
        if self.last_load is None:
            return
        ids, counted, probabilities = self.last_load
        self.last_load = None
        gone = sum(1 for i in ids if i not in self.map.entries)
        if gone == counted:
            return
        if gone == 0:   # a tallied load took at least one: the view has not shown the pile's change
            # (two 20-yard runs: the map's 0 was right in 1 of 22 disagreements, the count in 21)
            self._emit("check", self.state, f"not rechecked: counted {counted}, but no log of its pile "
                                            f"has left the map yet")
            return
        top = self.count_top
        fused = counted if probabilities is None else fused_count(probabilities, gone, self.settings.map_count_right)
        if counted >= min(top, self.settings.count_saturates_at) and gone > counted:   # the count saturates
            what = "the top class" if counted >= top else f"read as {counted} or more"
            self._correct(gone - counted, f"{counted} counted is {what}, {gone} logs left the pile")
        elif fused != counted:
            p = ", ".join(f"{v:.2f}" for v in probabilities)
            self._correct(fused - counted, f"counted {counted} (class probabilities {p}), {gone} logs left "
                                           f"the pile: {fused} is the likelier load")
        else:
            self._emit("check", self.state, f"disagreement: counted {counted}, {gone} logs left the pile")

    def _correct(self, change: int, why: str) -> None:
        self.inventory.logs_loaded += change
        self._out.append(self.inventory)
        self._emit("check", self.state, f"recounted {change:+d}: {why}; inventory {self.inventory.logs_loaded}")

    def _target_entry(self):
        """The mapped log the grasp was aimed at (nearest the grasp point in the target pile)."""
        if self.grasp is None or self.target is None:
            return None
        ids = {log.id for log in self.target.logs}
        pool = [e for e in self.map.targets() if e.id in ids]
        return self.map.nearest((self.grasp.position.x, self.grasp.position.y), pool)

    def _slid_to_balance(self, grasp, entry):
        """The grasp moved along its tongs' axis towards the middle of the log it closes on, as
        far (all, 3/4, 1/2 or 1/4 of the way) as no other mapped log lies over the log there; None:
        already near the middle, not along the log, or no room. A log held off its middle hangs
        pitched (40 deg at 0.5 m in the plant), creeps out of the tongs and tips off the bolsters."""
        s = self.settings
        if yaw_gap(entry.log.yaw, grasp.yaw) > s.load_axis_tolerance_rad:
            return None
        u = np.array([math.cos(grasp.yaw), math.sin(grasp.yaw)])
        g = np.array([grasp.position.x, grasp.position.y])
        along = float((entry.xy - g) @ u)
        if abs(along) < s.balance_slide_min_m:
            return None
        top = float(entry.point[2] + 0.5 * entry.log.diameter)
        others = [e for e in self.map.targets() if e.id != entry.id and e.point[2] > entry.point[2]]
        for share in (1.0, 0.75, 0.5, 0.25):
            xy = g + share * along * u
            if abs(share * along) < s.balance_slide_min_m:
                break
            if not any(_segment_gap(xy, e) < 0.5 * (entry.log.diameter + e.log.diameter) + s.balance_clearance_m
                       for e in others):
                z = grasp.position.z + share * (top - grasp.position.z)
                return _moved(grasp, (xy[0], xy[1], z), grasp.yaw)
        return None

    def _grasp_from_map(self, grasp):
        """A grasp across the middle of the top mapped log of the target near `grasp` (on its top
        surface, the tongs closing across its axis)."""
        ids = {log.id for log in self.target.logs}
        pool = [e for e in self.map.targets() if e.id in ids]
        xy = (grasp.position.x, grasp.position.y)
        near = [e for e in pool if float(np.linalg.norm(e.xy - np.asarray(xy))) <= self.settings.map_match_m * 2]
        entry = max(near, key=lambda e: e.point[2]) if near else self.map.nearest(xy, pool)
        log = entry.log
        x, y, z = entry.point
        return _moved(grasp, (x, y, z + 0.5 * log.diameter), log.yaw)

    def _held_offsets(self) -> list[float]:
        """Where the centres of the mapped logs that the tongs closed across lie from the grasp
        centre along the hinge axis, m: the log aimed at first, then the others across the tongs,
        nearest first. Empty when the tongs did not close across the log aimed at. The second log
        of a load is often held far off its middle: loads of two lost it over a bolster in the
        yard (seeds 204, 213, 219: the log aimed at was held within 0.2 m of its middle)."""
        entry = self._target_entry()
        if entry is None:
            return []
        s = self.settings
        hinge = grapple_yaw({"slew": self.slew, "rotator": self.rotator})
        if yaw_gap(entry.log.yaw, hinge) > s.load_axis_tolerance_rad:
            return []
        centre = np.array([self.grasp.position.x, self.grasp.position.y])
        axis = np.array([math.cos(hinge), math.sin(hinge)])
        ids = {log.id for log in self.target.logs}
        rows = []
        for e in self.map.targets():
            if e.id not in ids or yaw_gap(e.log.yaw, hinge) > s.load_axis_tolerance_rad:
                continue
            d = e.xy - centre
            along = float(d @ axis)
            lateral = float(np.linalg.norm(d - along * axis))
            half = 0.5 * e.log.length
            if e is entry or (lateral <= s.held_lateral_m and abs(along) <= half
                              and abs(e.point[2] - entry.point[2]) <= s.held_lateral_m):
                rows.append((e is not entry, lateral, float(np.clip(along, -half, half))))
        return [along for *_, along in sorted(rows)]

    def _load_offset(self) -> tuple[float, int, str]:
        """The load's centre from the grasp centre along the hinge axis, how many logs it was
        taken from and how they are known: held_load.load_centre of the `held` logs, as perception
        saw them in the tongs at the count pose, else as they were mapped before the grasp (0 from
        no log when neither is known)."""
        count, window = max(self.held, 1), self.settings.held_window_m
        seen = load_offset_seen(self.held_views, count, window) if self.settings.held_from_view else None
        if seen is not None:
            return seen, count, f"seen in {sum(1 for v in self.held_views if v)} of {len(self.held_views)} frames"
        offsets = self.held_offsets[:count]
        return (load_centre(offsets, window), len(offsets), "mapped") if offsets else (0.0, 0, "")

    def _placed(self, drop) -> tuple[tuple[float, float, float], float]:
        """The drop point and directed hinge yaw that put the held log's centre, not the grasp
        centre, where `drop` plans the load: of the two ways along the bunk, the one the rotator
        turns less to. A log held off its centre would otherwise lie on one bolster and tip off."""
        b = desc.BUNK
        bearing = float(bearing_of(np.array([drop.point[:2]]))[0])
        ways = (wrap_angle(drop.yaw), wrap_angle(drop.yaw + math.pi))
        yaw = min(ways, key=lambda w: abs(rotator_for(bearing, w) - self.rotator))
        limit = 0.5 * b.length - self.settings.drop_end_margin_m
        self.load_offset, logs, known = self._load_offset()
        x = drop.point[0] - self.load_offset * math.cos(yaw)
        y = drop.point[1] - self.load_offset * math.sin(yaw)
        x = float(np.clip(x, b.centre[0] - limit, b.centre[0] + limit))
        if abs(self.load_offset) >= 0.05:
            what = f"log held ({known})" if logs <= 1 else f"load of {logs} logs held ({known})"
            self._emit("check", self.state, f"{what} {self.load_offset:+.2f} m off its centre: dropped at "
                                            f"x {x:.2f} instead of {drop.point[0]:.2f}")
        return (x, y, drop.point[2]), yaw

    def _pile_diameter(self) -> float:
        """The target pile's median log diameter (bunk_log_diameter_m when none is known), m."""
        logs = self.target.logs if self.target is not None else []
        return float(np.median([log.diameter for log in logs])) if logs else self.settings.bunk_log_diameter_m

    def _bunk_top(self) -> float | None:
        """The top of the load in the bunk by the inventory (a log above its layers, as loads lie
        unevenly), m; None when empty."""
        n = self.inventory.logs_loaded
        if n <= 0:
            return None
        d = self._fill_diameter(self.settings.bunk_log_diameter_m)
        return desc.BUNK.bed_height + fill_height(n, d) + d

    def _fill_diameter(self, default: float) -> float:
        """The diameter the logs already loaded fill the bunk by (theirs, not the next pile's: a
        pile seen as one thick log once made a bunk of 6 logs look full)."""
        return float(np.median(self.loaded_diameters)) if self.loaded_diameters else default

    def _drop(self):
        s = self.settings
        diameter = self._pile_diameter()
        return next_drop(self.inventory.logs_loaded, self.inventory.grasps_succeeded, diameter,
                         max(self.held, 1), s.bunk_drop_clearance_m, self._fill_diameter(diameter))

    # --- operator ------------------------------------------------------------------------------
    def start(self, now: float) -> list:
        if self.state in IDLE_STATES:
            self.failed_cycles = 0
            self.empty_perceptions = 0
            self.finish_reason = ""
            if self.settings.mode == "pick":
                self.map.clear()   # each pick is a fresh scene
                self.failed_spots.clear()
                self._go("home", now, "start")
            else:
                self.looks = self.map.scan_plan(self.slew)
                self._emit("transition", "decide", f"scanning the yard from {len(self.looks)} views")
                resumed, self.resumed = self.resumed, False
                inv = self.inventory
                if resumed and inv.held_pending > 0:
                    self._new_cycle(now)
                    self.held = inv.held_pending
                    self._go("unload", now, f"restarted holding {self.held} counted log(s): unloading them")
                elif resumed and inv.grasping:
                    self._new_cycle(now)
                    self.miss = "restarted during a grasp: tongs opened where they were"
                    self._go("release", now, "restarted during a grasp: opening the tongs first")
                else:
                    self._decide(now)
        return self._flush()

    def stop(self, now: float, reason: str = "stopped by operator") -> list:
        if self.state not in IDLE_STATES:
            self._out.append(MotionCommand(self._next_id(), "stop"))
            self._finish(now, reason, to="stopped")
        return self._flush()

    def pause(self, now: float) -> list:
        if self.state in WAITING_STATES:
            self._out.append(MotionCommand(self._next_id(), "stop"))
            self.paused_state = self.state
            self._go("paused", now, "paused by operator")
        return self._flush()

    def resume(self, now: float) -> list:
        if self.state == "paused":
            self._emit("transition", self.paused_state, "resumed by operator")
            self.state, self.entered = self.paused_state, now
            self._enter(now)
        return self._flush()

    # --- inputs --------------------------------------------------------------------------------
    def on_slew(self, slew: float, rotator: float | None = None, joints: dict[str, float] | None = None) -> None:
        """The measured slew and rotator; `joints`: every encoder's (for the grasp centre)."""
        self.slew = float(slew)
        if rotator is not None:
            self.rotator = float(rotator)
        if joints is not None:
            self.joints = joints

    def on_logs(self, msg, now: float) -> list:
        fresh = stamp_of(msg) >= self.entered + self.settings.perceive_settle_s
        if self.state == "perceive" and fresh:
            if self.settings.mode == "pick":
                self._observe(msg, now)
                if self.map.targets():
                    self._go("cluster", now, f"{len(msg.logs)} logs seen")
                else:
                    self._empty_view(now)
            else:
                self._observe(msg, now)
                self._emit("transition", "decide", f"{len(msg.logs)} logs seen at slew {self.slew:.2f} rad")
                self._decide(now)
        elif self.state == "verify" and fresh and self.settings.verify_source == "perception":
            remaining = self._logs_left_in_pile(msg)
            self._verified(now, len(self.target.logs) - remaining, "perception")
        elif self.state == "verify" and stamp_of(msg) >= self.counting_from and self.joints is not None:
            # the load hangs still facing the camera: where its logs lie in the tongs
            s = self.settings
            self.held_views.append(self._in_tongs(msg, s.held_below_m, s.held_above_m, s.held_centre_dz_m))
        elif (self.state == "unload" and self.place == "look" and stamp_of(msg) >= self.place_from
              and self.joints is not None):
            # over the bunk, side-on to the camera; the logs loaded lie lower than the load hangs
            s = self.settings
            self.place_views.append(self._in_tongs(msg, min(s.held_below_m, s.place_stage_m + s.bunk_drop_clearance_m),
                                                   s.place_above_m, s.place_above_m))
            if len(self.place_views) >= s.place_views:
                self._lower_placed(now)
        return self._flush()

    def _in_tongs(self, msg, below_m: float, above_m: float, centre_dz_m: float) -> list[float]:
        """held_load.logs_in_tongs of a LogArray, for the joints measured last."""
        s = self.settings
        lengths = [log.length for log in self.target.logs] if self.target is not None else []
        whole = s.held_min_length_share * float(np.median(lengths)) if lengths else 0.0
        return logs_in_tongs(msg.logs, plumb_grasp_centre(self.joints), grapple_yaw(self.joints),
                             s.held_lateral_m, below_m, above_m, centre_dz_m, whole)

    def _lower_placed(self, now: float) -> None:
        """Lower the load held over the bunk, moved along it by how far its logs' middle, as seen
        there, lies from where the drop was planned to put it (the load's, not the grasp centre's)."""
        s, b = self.settings, desc.BUNK
        (x, y, z), yaw, planned_middle = self.place_drop
        offset = load_offset_seen(self.place_views, max(self.held, 1), s.held_window_m)
        frames = f"{sum(1 for v in self.place_views if v)} of {len(self.place_views)} frames"
        if offset is None:
            self._emit("check", self.state, f"no held log seen over the bunk ({frames}): lowered where planned")
        else:
            centre = plumb_grasp_centre(self.joints)
            middle = float(centre[0]) + offset * math.cos(grapple_yaw(self.joints))
            limit = 0.5 * b.length - s.drop_end_margin_m
            moved = float(np.clip(x + planned_middle - middle, b.centre[0] - limit, b.centre[0] + limit))
            seen = f"the load's middle seen at x {middle:.2f} over the bunk ({frames}, planned {planned_middle:.2f})"
            if abs(moved - x) >= s.place_tolerance_m:
                self._emit("check", self.state, f"{seen}: lowered at x {moved:.2f} instead of {x:.2f}")
                x = moved
            else:
                self._emit("check", self.state, f"{seen}: lowered where planned")
        self.place, self.entered, self.dropped_at = "drop", now, (x, y)
        self._out.append(MotionCommand(self._next_id(), "unload", point=(x, y, z), yaw=yaw))

    def _empty_view(self, now: float) -> None:
        self.empty_perceptions += 1
        if self.empty_perceptions >= self.settings.clear_confirmations:
            self._finish(now, f"area clear: no logs in {self.empty_perceptions} perceptions")

    def on_clusters(self, msg, now: float) -> list:
        if self.state == "cluster" and stamp_of(msg) >= self.map_stamp - 1e-6:
            if msg.target_index < 0 or msg.target_index >= len(msg.clusters):
                if self.settings.mode == "pick":
                    self._go("perceive", now, "no pile among the logs")
                else:
                    self._emit("transition", "decide", "no pile among the map's logs")
                    self._decide(now)
            else:
                chosen, why = self._pile_to_take(msg)
                self.target = msg.clusters[chosen]
                self._go("render", now, f"pile {self.target.id} of {len(self.target.logs)} logs, "
                                        f"{self.target.distance_to_base:.2f} m out{why}")
        return self._flush()

    def _pile_to_take(self, msg) -> tuple[int, str]:
        """The clustering's target (the pile nearest the base, 3.2), unless in load mode another
        pile lies where a full bunk would hide it: that one first (the nearest such), and why."""
        if self.settings.mode != "load" or not self.settings.hidden_piles_first:
            return msg.target_index, ""
        pile = [i for i, cluster in enumerate(msg.clusters) for _ in cluster.logs]
        hidden = self.map.hidden_when_full([(log.pose.position.x, log.pose.position.y)
                                            for cluster in msg.clusters for log in cluster.logs])
        first = min((i for i, h in zip(pile, hidden) if h), default=msg.target_index)   # nearest first
        return first, "" if first == msg.target_index else ": first, a loaded bunk would hide it"

    def on_virtual_depth(self, msg, now: float) -> list:
        if self.state == "render" and msg.request_id == self.request_id:
            self._go("grasp", now, f"virtual depth view {msg.view_index + 1}/{msg.view_count}")
        return self._flush()

    def on_grasp(self, msg, now: float) -> list:
        if self.state in ("render", "grasp") and msg.request_id == self.request_id:
            p = msg.position
            if not all(math.isfinite(v) for v in (p.x, p.y, p.z, msg.yaw)):
                self._retry(now, "grasp is not finite")
            else:
                if self.state == "render":
                    self._go("grasp", now, "grasp arrived with the render")
                self.grasp, self.asked = msg, None
                entry = self._target_entry() if self.settings.mode == "load" else None
                if entry is not None and self._leave_if_tried(entry, msg):
                    self.grasp = None
                    self._emit("skip", "decide", f"grasp at ({p.x:.2f}, {p.y:.2f}) failed "
                                                 f"{self.settings.max_attempts_per_target} times already: target left")
                    self._abort_quietly(now)
                    return self._flush()
                failed_here = entry is not None and self._failures_at(msg, entry) > 0
                if entry is not None and (failed_here or msg.quality < self.settings.min_grasp_quality):
                    # the network's grasp here failed once (or it does not believe in it): take
                    # the mapped log itself, across its middle, where it hangs level
                    why = ("a grasp here failed before" if failed_here
                           else f"grasp quality {msg.quality:.2f} below {self.settings.min_grasp_quality}")
                    self.asked, self.grasp = msg, self._grasp_from_map(msg)
                    msg = self.grasp
                    p = msg.position
                    self._emit("retry", "execute", f"{why}: across the mapped log's middle instead")
                elif entry is not None and self.settings.balance_grasps:
                    slid = self._slid_to_balance(msg, entry)
                    if slid is not None:
                        self.asked, self.grasp = msg, slid
                        self._emit("check", "grasp", f"grasp slid {math.dist((p.x, p.y), (slid.position.x, slid.position.y)):.2f} m "
                                                     f"along log {entry.id} towards its middle")
                        msg, p = slid, slid.position
                self._go("execute", now, f"grasp at ({p.x:.2f}, {p.y:.2f}, {p.z:.2f}) yaw "
                                         f"{msg.yaw:.2f} quality {msg.quality:.2f}")
        return self._flush()

    def on_motion_status(self, msg, now: float) -> list:
        if (self.state not in MOTION_STATES or msg.request_id != self.request_id or msg.state == "running"
                or (self.state == "unload" and self.place == "look")):
            return self._flush()
        if self.state == "verify":       # the load turned to the camera (or could not be): count it
            self.counting_from = now + self.settings.perceive_settle_s
        elif msg.state == "refused":
            self._refused(now, msg.reason)
        elif msg.state == "failed":
            self._retry(now, f"motion failed in {msg.phase}: {msg.reason}")
        elif msg.state == "done":
            if self.state == "home":
                self._new_cycle(now)
                self._go("perceive", now, "crane home")
            elif self.state == "look":
                self.looks_refused = 0
                self._go("perceive", now, f"looking from slew {self.look_slew:.2f} rad")
            elif self.state == "execute":
                if self.settings.mode == "pick":
                    self._finish(now, "picked: grasp executed and load lifted")
                else:
                    self.held_offsets, self.held_views = self._held_offsets(), []
                    self._go("verify", now, "grasp executed and lifted")
            elif self.state == "unload" and self.place == "stage":
                self.place, self.place_views = "look", []
                self.place_from, self.entered = now + self.settings.perceive_settle_s, now
                self._emit("check", self.state, "load held over the bunk: looking where its logs hang")
            elif self.state == "unload":
                self._go("release", now, "load lowered over the bunk")
            else:
                self._tally(now)
        return self._flush()

    def _refused(self, now: float, reason: str) -> None:
        if self.state == "home":
            self._finish(now, f"crane cannot go home: {reason}")
        elif self.state == "look":
            self.looks_refused += 1
            if self.looks_refused >= self.settings.max_retries + 1:   # it would ask the same again
                self._finish(now, f"crane cannot move to look: {reason}")
                return
            self._emit("skip", "decide", f"look refused: {reason}")
            self._decide(now)
        elif self.state == "execute" and self.settings.mode == "load":
            entry = self._target_entry()
            if entry is not None:
                self.map.leave(entry, f"grasp refused: {reason}")
            self.grasp = None
            self._emit("skip", "decide", f"execute refused, target left in the yard: {reason}")
            self._abort_quietly(now)
        else:
            self._abort(now, f"{self.state} refused: {reason}")

    def _abort_quietly(self, now: float) -> None:
        """A skipped target counts as a failed cycle but is no reason to look again."""
        self.failed_cycles += 1
        if self.failed_cycles >= self.settings.max_failed_cycles:
            self._finish(now, f"giving up after {self.failed_cycles} failed cycles")
        else:
            self._publish_map(now)
            self._decide(now)

    def on_grapple_state(self, msg, now: float) -> list:
        s = self.settings
        trusted = s.verify_source == "grapple_state" and msg.count_confidence >= s.min_count_confidence
        if not trusted:
            return self._flush()
        if len(msg.count_probabilities):     # the counting network's classes: 0 .. top logs
            self.count_top = len(msg.count_probabilities) - 1
        if self.state == "verify" and stamp_of(msg) >= self.counting_from:
            self.counts.append(int(msg.log_count))
            self.openings.append(float(msg.opening_cm))
            if len(msg.count_probabilities):
                self.probabilities.append(np.asarray(msg.count_probabilities, float))
            if len(self.counts) >= s.verify_frames:
                held = median_count(self.counts)
                opening = float(np.median(self.openings))
                if len(self.probabilities) == len(self.counts) and len({len(v) for v in self.probabilities}) == 1:
                    self.held_probabilities = np.mean(self.probabilities, axis=0)
                p = self.held_probabilities
                if p is not None and self.first_view is None and float(np.max(p)) < s.second_view_below:
                    self._second_view(p)
                    return self._flush()
                if p is not None and self.first_view is not None and len(self.first_view) == len(p):
                    first = self.first_view   # independent looks: the class likeliest in both
                    self.held_probabilities = p = first * p / max(float(np.sum(first * p)), 1e-12)
                    held = int(np.argmax(p))
                    self._emit("check", self.state, f"second view: class probabilities {_probabilities(p)} "
                                                    f"(first {_probabilities(first)}): {held} log(s)")
                # tongs held open by a log the network missed; not after the bridge restarted during
                # the grasp: then the tongs stand where the restart left them (yard seed 204 under
                # --chaos took two empty grasps for loads of one); nor when two views agree on
                # nothing (yard seed 1010: the log fell in the first turn, both views said 0 and an
                # opening misread at -11 cm took the empty tongs for a load of one)
                two_views_say_empty = self.first_view is not None and p is not None and p[0] >= s.second_view_below
                if (held == 0 and s.mode == "load" and opening > s.held_open_min_cm and not two_views_say_empty
                        and self.bridge_back_at < self.grasp_sent_at):
                    held = 1
                    self.held_probabilities = None   # overruled: the network's no longer the count
                    self._emit("check", self.state, f"counted 0, but the tongs stand open ({opening:.0f} cm "
                                                    f"> {s.held_open_min_cm:.0f} cm): taken as 1 log held")
                p = self.held_probabilities
                self._verified(now, held, "grapple_state", "" if p is None else
                               f", class probabilities {_probabilities(p)}")
        return self._flush()

    def _second_view(self, probabilities) -> None:
        """An unsure count is taken again with the load turned about the vertical: frames from one
        pose agree with each other, right or wrong (two 20-yard runs: every count the network gave
        at 0.97 or more was right, 125 of 125 on seeds 900-919; below it 16 of 26)."""
        self.first_view = probabilities
        self.counts, self.openings, self.probabilities, self.counting_from = [], [], [], math.inf
        turn = self.settings.second_view_turn_rad
        self._emit("check", self.state, f"count unsure (class probabilities {_probabilities(probabilities)}): "
                                        f"counting again with the load turned {turn:.2f} rad")
        self._out.append(MotionCommand(self._next_id(), "face", yaw=turn))

    def on_service_back(self, service: str, now: float) -> list:
        """A service this step depends on came back (restarted): retry the step at once."""
        if service == "can_bridge":
            self.bridge_back_at = now
        if self.state in WAITING_STATES and service in self.depends_on():
            self._retry(now, f"{service} restarted")
        return self._flush()

    def tick(self, now: float) -> list:
        if self.state == "unload" and self.place == "look" and now - self.place_from > self.settings.place_look_s:
            self._lower_placed(now)
        if self.state in WAITING_STATES:
            step, since = self.state, self.entered
            if self.state == "verify" and self.settings.verify_source == "grapple_state":
                # the turn to the camera is a motion; the counting frames are due once it is done
                step, since = ("face", since) if self.counting_from == math.inf else ("verify", self.counting_from)
            limit = self.settings.timeouts_s[step]
            if now - since > limit:
                self._emit("timeout", self.state, f"no {'turn to the camera' if step == 'face' else 'answer'} within {limit:.0f} s")
                self._retry(now, f"timeout after {limit:.0f} s")
        return self._flush()

    # --- helpers -------------------------------------------------------------------------------
    def depends_on(self) -> tuple[str, ...]:
        """The services the current step waits on (a motion: the trajectory service and the CAN
        bridge, without whose joint_states it stalls)."""
        verify = {"grapple_state": ("counting",), "perception": ("perception",), "none": ()}
        motion = ("trajectory", "can_bridge")
        counting = verify[self.settings.verify_source] + (motion if self.counting_from == math.inf else ())
        return {"home": motion, "look": motion, "perceive": ("perception",), "cluster": ("clustering",),
                "render": ("rendering",), "grasp": ("grasp",), "execute": motion,
                "verify": counting, "unload": motion, "release": motion}.get(self.state, ())

    def _logs_left_in_pile(self, log_array) -> int:
        c = self.target.centre
        s = self.settings
        return sum(1 for log in log_array.logs
                   if log.pose.position.z <= s.ground_log_max_height_m
                   and math.hypot(log.pose.position.x - c.x, log.pose.position.y - c.y) <= s.pile_radius_m)

    def _verified(self, now: float, held: int, source: str, detail: str = "") -> None:
        if held > 0:
            self.held = held
            if self._drop() is None:
                self._emit("transition", "done", f"{held} log(s) held, no room for them")
                self._finish(now, f"bunk full: {self.inventory.logs_loaded} logs loaded")
                return
            if self.settings.mode == "load":
                self.inventory.held_pending, self.inventory.grasping = held, False
                self._out.append(self.inventory)
            self._go("unload", now, f"{held} log(s) held ({source}{detail})")
            return
        if self.settings.mode == "load" and source == "grapple_state":
            # a count can miss a log that is held: open the tongs over the pile before moving on,
            # so that whatever hangs there falls back where it came from, not on the way
            self.held, self.miss = 0, f"grasp missed: no log held ({source})"
            self._go("release", now, "no log counted: opening over the pile")
            return
        self._abort(now, f"grasp missed: no log held ({source})")

    def _tally(self, now: float) -> None:
        inv = self.inventory
        if self.miss:
            reason, self.miss = self.miss, ""
            if inv.grasping:
                inv.grasping = False
                self._out.append(inv)
            self._abort(now, reason)
            return
        self._emit("transition", "tally", "unloaded into the bunk")
        inv.cycles += 1
        inv.grasps_succeeded += 1
        inv.logs_loaded += self.held
        inv.held_pending, inv.grasping = 0, False
        self.loaded_diameters += [self._pile_diameter()] * self.held
        inv.cycle_times.append(now - (self.cycle_start if self.cycle_start is not None else now))
        self.failed_cycles = 0
        self._out.append(inv)
        self.cycle_start = None
        if self.grasp is not None:     # None: a load a restarted coordinator found in the tongs
            pile = [log.id for log in self.target.logs]
            for eid in [i for i in pile if i in self.fallen_pending]:
                self._fell(eid, "grasped again")
            self.map.grasped_at((self.grasp.position.x, self.grasp.position.y), pile, now, self.held)
            self.last_load = (pile, self.held, self.held_probabilities)
            self.carries.append(Carry(self.cycle, (self.grasp.position.x, self.grasp.position.y),
                                      self.dropped_at, self.held, now))
            self.revisit = (self.grasp.position.x, self.grasp.position.y)
        self._emit("transition", "decide", f"{self.held} log(s) loaded, {inv.logs_loaded} in the bunk")
        self._decide(now)
