"""The yard map: logs fused over the crane camera's views into one persistent map in the base frame
(pure: observations and times in, map out).

A view at a slew angle re-observes the mapped logs it can see: a log seen again is updated (a log
that moved is re-observed in place), one it should have seen but did not is missed, and after
`miss_limit` misses (one, for the logs of a pile just grasped) it leaves the map. The reachable
area is cut into bearing sectors; a sector is clear when a view has seen it, with no log to load
in it, since it last changed (a grasp there, a log appearing, moving or vanishing).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cameras.coverage import CraneCameraCoverage, YardArea, bearing_of, behind_box, in_bunk_area
from crane import description as desc
from crane.kinematics import UnreachableError, solve_grasp_ik
from schemas import codec, frames


@dataclass
class MapLog:
    id: int
    log: Any                    # loader_msgs/Log, the latest observation (its id is the map's)
    seen: int = 1
    misses: int = 0
    left_reason: str = ""       # set: left in the yard, no longer a target
    moved_out: bool = False     # out of reach where the crane put it (a target moved, or new on seen ground)

    @property
    def put_out_of_reach(self) -> bool:
        """Left out of reach where the crane put it: the job's log, so the yard is not clear."""
        return self.moved_out and self.left_reason.startswith(REACH_REASONS)

    @property
    def xy(self) -> np.ndarray:
        p = self.log.pose.position
        return np.array([p.x, p.y])

    @property
    def point(self) -> np.ndarray:
        p = self.log.pose.position
        return np.array([p.x, p.y, p.z])


def yaw_gap(a: float, b: float) -> float:
    """Angle between two log axes (undirected), rad in [0, pi/2]."""
    d = (a - b) % math.pi
    return min(d, math.pi - d)


REACH_REASONS = ("beyond reach", "out of reach")
# A log found out of reach where the ground had been seen before a grasp and no log was mapped:
# dropped or pushed there by the crane (yard seed 213: one knocked out to 7.2 m in a grasp, and
# the job said "area clear" over it). It was the job's, so the yard is not clear.
MOVED_OUT = "not there before the crane's grasps: dropped or pushed out of reach"


UNDER_BUNK = "under the bunk, fallen between its bolsters: the tongs cannot get in there"
LEANING_ON_BUNK = ("leaning on the bunk, fallen off a load with one end on the ground: the tongs cannot "
                   "close around it beside the bolsters and stakes")
# Logs there that only a load can have left, each taken off the inventory when found: the reason
# it is left, and how the inventory's correction says where it lay.
FALLEN_AT_BUNK = {UNDER_BUNK: "under the bunk", LEANING_ON_BUNK: "leaning on the bunk"}

# A loaded log overhangs the bunk's ends (a 2.8 m log placed 0.3 m from an end of the 2.4 m bed
# reaches 1.3 m past it): seen there at bed height, its end is in the bunk, not a log beside it
# (a yard run mapped one such end as a log fallen off the load, took it off the inventory and
# tried to grasp it).
BUNK_OVERHANG_M = 1.3
# Loaded logs lie near level on the layer under them. One whose centre of mass went past a
# bolster tips over it, one end on the ground: the plant leaves such logs at 33-39 deg with their
# centroid at 0.84-0.92 m, over the bunk's footprint (yard seeds 204, 205, 213, 216 counted five
# of them as loaded and ended "area clear").
LOADED_MAX_PITCH_RAD = 0.35


def _over_bunk(log) -> bool:
    """Over the bunk's footprint (with a margin for the estimate, and the overhang past its ends)
    and no lower than its bed; below that it lies on the ground, beside the bunk or under it."""
    p = log.pose.position
    b = desc.BUNK
    return (abs(p.x - b.centre[0]) <= 0.5 * b.length + BUNK_OVERHANG_M
            and abs(p.y - b.centre[1]) <= 0.5 * b.width + 0.2 and p.z >= b.bed_height - 0.3)


def one_per_log(logs: list) -> list:
    """The logs of one view, a log seen twice kept once (the first): two cylinders along the same
    line (axes within 0.3 rad, the centroids' offset across the axis and in height under half the
    thinner diameter) that overlap along it are one log, seen whole or in pieces (yard seed 608:
    a log leaning on the bunk came twice, 1 cm apart, and was taken off the inventory twice; 612:
    one at the bunk's end was mapped twice). Stacked logs lie a diameter apart, logs end to end
    do not overlap."""
    kept: list = []
    for log in logs:
        if not any(_same_cylinder(log, other) for other in kept):
            kept.append(log)
    return kept


def _same_cylinder(a, b) -> bool:
    if yaw_gap(a.yaw, b.yaw) >= 0.3:
        return False
    pa, pb = a.pose.position, b.pose.position
    d = np.array([pb.x - pa.x, pb.y - pa.y])
    u = np.array([math.cos(a.yaw), math.sin(a.yaw)])
    along, across = abs(float(d @ u)), abs(float(d[0] * u[1] - d[1] * u[0]))
    thin = 0.5 * min(a.diameter, b.diameter)
    return across < thin and abs(pb.z - pa.z) < thin and along < 0.5 * (a.length + b.length)


def under_bunk(log) -> bool:
    """A log inside the bunk's footprint but below its bed: fallen through between the bolsters."""
    p = log.pose.position
    b = desc.BUNK
    return bool(in_bunk_area(np.array([[p.x, p.y, 0.0]]), 0.0)[0]) and p.z < b.bed_height - 0.3


def leaning_on_bunk(log) -> bool:
    """A log over the bunk tipped steeply with its centroid below the top of the layer it would lie
    in: fallen off a load, leaning on a bolster (one tilted on top of the load is still loaded)."""
    return (_over_bunk(log) and abs(log.pitch) > LOADED_MAX_PITCH_RAD
            and log.pose.position.z < desc.BUNK.bed_height + 0.15)


def in_bunk(log) -> bool:
    """A log loaded in the bunk: over it and not leaning off it (nor under it)."""
    return _over_bunk(log) and not leaning_on_bunk(log)


def fallen_at_bunk(log) -> str:
    """Why a mapped log at the bunk cannot be loaded from where it lies ("" when it can)."""
    return UNDER_BUNK if under_bunk(log) else LEANING_ON_BUNK if leaning_on_bunk(log) else ""


def reach_problem(point, yaw: float) -> str:
    """"" when the crane can put its grasp centre on the log's centroid, else why not."""
    r = math.hypot(point[0] - desc.DH_TABLE[0].a, point[1])
    try:
        solve_grasp_ik(point, yaw)
    except UnreachableError as exc:
        return f"beyond reach: {r:.1f} m from the slew axis" if "reach" in str(exc) else f"out of reach: {exc}"
    return ""


@dataclass
class Sectors:
    """Bearing sectors of the area points: when each point was last seen, each sector last changed."""
    edges: np.ndarray
    point_sector: np.ndarray
    point_seen: np.ndarray = field(init=False)
    changed: np.ndarray = field(init=False)
    hidden: np.ndarray = field(init=False)     # points no look pose sees now (behind the loaded bunk)

    def __post_init__(self):
        self.point_seen = np.full(len(self.point_sector), -math.inf)
        self.changed = np.zeros(len(self.edges) - 1)
        self.hidden = np.zeros(len(self.point_sector), bool)

    @property
    def count(self) -> int:
        return len(self.changed)

    def stale_points(self) -> np.ndarray:
        """Points not seen since their sector last changed (of those a look can see now)."""
        return (self.point_seen <= self.changed[self.point_sector]) & ~self.hidden

    def seen(self) -> np.ndarray:
        """When every point of each sector had been seen (-inf: not yet)."""
        out = np.full(self.count, math.inf)
        np.minimum.at(out, self.point_sector, np.where(self.hidden, math.inf, self.point_seen))
        return out

    @property
    def centres(self) -> np.ndarray:
        return 0.5 * (self.edges[:-1] + self.edges[1:])

    def of(self, xy) -> int:
        b = float(bearing_of(np.asarray(xy, float).reshape(1, -1))[0])
        return int(np.clip(np.searchsorted(self.edges, b) - 1, 0, len(self.edges) - 2))


class YardMap:
    def __init__(self, coverage: CraneCameraCoverage, area_points: np.ndarray, sector_rad: float,
                 look_slews: np.ndarray, match_m: float = 0.6, match_yaw_rad: float = 0.5,
                 moved_m: float = 0.3, miss_limit: int = 2):
        self.coverage = coverage
        self.points = np.asarray(area_points, float)
        lo, hi = desc.JOINT_LIMITS["slew"]
        edges = np.linspace(lo, hi, max(1, int(round((hi - lo) / sector_rad))) + 1)
        sector = np.clip(np.searchsorted(edges, bearing_of(self.points)) - 1, 0, len(edges) - 2)
        self.match_m, self.match_yaw, self.moved_m = match_m, match_yaw_rad, moved_m
        self.miss_limit = miss_limit
        # What each look pose sees: a point that no look pose sees is not part of the area.
        self.look_slews = np.asarray(look_slews, float)
        self.look_masks = np.array([coverage.visible(self.points, float(c)) for c in self.look_slews])
        keep = self.look_masks.any(axis=0)
        self.points, self.look_masks = self.points[keep], self.look_masks[:, keep]
        self.sectors = Sectors(edges, sector[keep])
        # Ground around the bunk, outside the area (no targets there, the far end is past the
        # slewing range): only when each point was last seen, to tell a log fallen off a load
        # from one that lay there before.
        b = desc.BUNK
        xs = b.centre[0] + np.arange(-0.5 * b.length - 2.0, 0.5 * b.length + 2.0 + 1e-9, 0.25)
        ys = b.centre[1] + np.arange(-0.5 * b.width - 2.0, 0.5 * b.width + 2.0 + 1e-9, 0.25)
        around = np.array([(x, y, 0.0) for x in xs for y in ys])
        self.watch_points = around[~in_bunk_area(around, 0.2)]
        self.clear()

    @classmethod
    def from_settings(cls, s) -> "YardMap":
        """The map of a coordinator's [coordinator] settings: area, sectors, look poses."""
        coverage = CraneCameraCoverage(desc.HOME_JOINTS, s.camera_range_m)
        lo, hi = desc.JOINT_LIMITS["slew"]
        looks = np.arange(lo, hi + 1e-9, math.radians(s.look_step_deg))
        return cls(coverage, YardArea(tuple(s.yard_radius_m)).points(), math.radians(s.sector_deg), looks,
                   match_m=s.map_match_m, moved_m=s.map_moved_m, miss_limit=s.map_miss_limit)

    def clear(self) -> None:
        """Forget every log and view (a new scene)."""
        self.entries: dict[int, MapLog] = {}
        self.next_id = 1
        self.just_grasped: set[int] = set()     # ids of the pile last grasped: one miss removes them
        self.sectors.point_seen[:] = -math.inf
        self.sectors.changed[:] = 0.0
        self.watch_seen = np.full(len(self.watch_points), -math.inf)
        self.gone_xy: list[np.ndarray] = []     # where logs left the map unseen (not grasped there)
        self.grasps: list[tuple[np.ndarray, float]] = []   # where and when the crane grasped
        self.bunk_top = None                    # top of the load in the bunk (None: empty), m
        self.seen_masks = self.look_masks       # what each look pose sees past the load
        self.sectors.hidden[:] = False

    # --- what the loaded bunk hides
    def set_bunk_load(self, top_z: float | None) -> None:
        """The load in the bunk reaches `top_z` (None: empty). Loaded logs hide the ground behind
        the bunk from the crane camera on the column (yard seed 903: a pile 6.1 m out behind it,
        seen in the scan, went "gone" from the map once the bunk was loaded, and the job said
        "area clear" with its three logs there): that ground is not stale, and logs mapped there
        are not missed, while no look pose sees it."""
        if top_z == self.bunk_top:
            return
        self.bunk_top = top_z
        self.seen_masks = np.array([mask & ~self._behind_load(self.points, float(slew))
                                    for slew, mask in zip(self.look_slews, self.look_masks)])
        self.sectors.hidden = ~self.seen_masks.any(axis=0)

    def _behind_load(self, points: np.ndarray, slew: float, top: float | None = None) -> np.ndarray:
        top = self.bunk_top if top is None else top
        if top is None:
            return np.zeros(len(points), bool)
        b = desc.BUNK
        lo = (b.centre[0] - 0.5 * b.length, b.centre[1] - 0.5 * b.width, b.bed_height)
        hi = (b.centre[0] + 0.5 * b.length, b.centre[1] + 0.5 * b.width, top)
        return behind_box(points, self.coverage.origin(slew), lo, hi)

    def _sees(self, points: np.ndarray, slew: float, top: float | None = None) -> np.ndarray:
        """What a view from `slew` sees of `points`: in the frustum, not behind the boom or the load
        (the bunk's, or one reaching `top`)."""
        return self.coverage.visible(points, slew) & ~self._behind_load(points, slew, top)

    def hidden_from_every_look(self, xy) -> bool:
        point = np.array([[xy[0], xy[1], 0.0]])
        return not any(bool(self._sees(point, float(slew))[0]) for slew in self.look_slews)

    def hidden_when_full(self, xy) -> np.ndarray:
        """Bool per (N, 2) ground point: no look pose would see it over a bunk loaded to the tops
        of its stakes."""
        xy = np.asarray(xy, float).reshape(-1, 2)
        points = np.column_stack([xy, np.zeros(len(xy))])
        top = desc.BUNK.bed_height + desc.BUNK.stake_height
        seen = np.zeros(len(points), bool)
        for slew in self.look_slews:
            seen |= self._sees(points, float(slew), top)
        return ~seen

    # --- where to look
    def scan_plan(self, slew: float) -> list[float]:
        """Look poses that together see the whole area, in one slewing sweep from `slew`
        (greedy set cover over the look poses)."""
        need = np.ones(len(self.points), bool)
        chosen: list[float] = []
        while need.any():
            best = int(np.argmax((self.look_masks & need).sum(axis=1)))
            chosen.append(float(self.look_slews[best]))
            need &= ~self.look_masks[best]
        chosen.sort()
        if chosen and abs(chosen[-1] - slew) < abs(chosen[0] - slew):
            chosen.reverse()
        return chosen

    def look_for_sector(self, sector: int, slew: float) -> float:
        """The look pose that sees most of `sector` (the nearest `slew` of equals)."""
        return self._best_look(self.sectors.point_sector == sector, slew)

    def look_for_stale(self, slew: float) -> float:
        """The look pose that sees the most points not seen since they changed."""
        return self._best_look(self.sectors.stale_points(), slew)

    def _best_look(self, wanted: np.ndarray, slew: float) -> float:
        gains = (self.seen_masks & wanted).sum(axis=1)
        best = np.flatnonzero(gains == gains.max())
        return float(self.look_slews[best[np.argmin(np.abs(self.look_slews[best] - slew))]])

    def _has_area(self) -> np.ndarray:
        return np.bincount(self.sectors.point_sector, minlength=self.sectors.count) > 0

    # --- queries
    def targets(self) -> list[MapLog]:
        return [e for e in self.entries.values() if not e.left_reason]

    def left(self) -> list[MapLog]:
        return [e for e in self.entries.values() if e.left_reason]

    def sector_clear(self) -> np.ndarray:
        s = self.sectors
        busy = np.zeros(s.count, bool)
        for e in self.targets():
            busy[s.of(e.xy)] = True
        return ~self._has_area() | ((s.seen() > s.changed) & ~busy)

    def stale_sectors(self) -> np.ndarray:
        """Sectors not seen since they last changed (never seen ones included)."""
        stale = np.zeros(self.sectors.count, bool)
        stale[self.sectors.point_sector[self.sectors.stale_points()]] = True
        return stale

    def area_clear(self) -> bool:
        return not self.targets() and bool(self.sector_clear().all())

    def nearest(self, xy, among: list[MapLog] | None = None) -> MapLog | None:
        pool = self.targets() if among is None else among
        if not pool:
            return None
        return min(pool, key=lambda e: float(np.linalg.norm(e.xy - np.asarray(xy, float)[:2])))

    # --- updates
    def observe(self, log_array, slew: float, now: float) -> list[str]:
        """Fuse one view taken at `slew` (crane at rest); returns what changed, as text."""
        notes: list[str] = []
        s = self.sectors
        in_view = self._sees(self.points, slew)
        before = now - 1e-3    # what this view shows changed before it was taken
        # logs in the bunk are loaded, not mapped; one under its bed, fallen between the bolsters, is,
        # and so is one on the ground beside it (fallen off a load there: seed 202 said "area clear"
        # over a log lying against the bunk's side)
        observed = one_per_log([log for log in log_array.logs if not in_bunk(log)])
        unmatched = set(range(len(observed)))
        live = [e for e in self.entries.values()]
        # greedy nearest matching, closest pairs first
        pairs = sorted(((float(np.hypot(o.pose.position.x - e.xy[0], o.pose.position.y - e.xy[1])), i, e.id)
                        for i, o in enumerate(observed) for e in live), key=lambda p: p[0])
        matched_entries: set[int] = set()
        for dist, i, eid in pairs:
            if dist > self.match_m or i not in unmatched or eid in matched_entries:
                continue
            e = self.entries[eid]
            if yaw_gap(observed[i].yaw, e.log.yaw) > self.match_yaw and dist > 0.5 * self.match_m:
                continue
            unmatched.discard(i)
            matched_entries.add(eid)
            if dist > self.moved_m:
                notes.append(f"log {eid} moved {dist:.2f} m")
                self._changed(e.xy, before)
                self._changed(observed[i], before)
            e.log = self._with_id(observed[i], eid)
            e.seen, e.misses = e.seen + 1, 0
            was_target = not e.left_reason
            if fallen := fallen_at_bunk(e.log):
                e.left_reason = fallen
            elif not e.left_reason or e.left_reason.startswith(REACH_REASONS):   # it may have rolled
                e.left_reason = reach_problem(e.point, e.log.yaw)
            if was_target and dist > self.moved_m and e.left_reason.startswith(REACH_REASONS):
                e.moved_out = True      # a target that moved out of reach (yard seed 600: pushed by grasps)
        for i in sorted(unmatched):
            e = self._add(observed[i], before)
            if fallen := fallen_at_bunk(e.log):
                e.left_reason = fallen
            notes.append(f"log {e.id} new at ({e.xy[0]:.2f}, {e.xy[1]:.2f})"
                         + (f", {e.left_reason}" if e.left_reason else ""))
        if live:
            should_see = self._sees(np.array([[*e.xy, 0.0] for e in live]), slew)
            for e, visible in zip(live, should_see):
                if not visible or e.id in matched_entries or self._stays_fallen(e):
                    continue
                e.misses += 1
                if e.misses >= (1 if e.id in self.just_grasped else self.miss_limit):
                    if e.id not in self.just_grasped:
                        self.gone_xy.append(e.xy.copy())
                    del self.entries[e.id]
                    self._changed(e.xy, before)
                    notes.append(f"log {e.id} gone")
        self.just_grasped -= {eid for eid in self.just_grasped if eid not in self.entries or eid in matched_entries}
        s.point_seen[in_view] = now
        self.watch_seen[self._sees(self.watch_points, slew)] = now
        return notes

    @staticmethod
    def _stays_fallen(e: MapLog) -> bool:
        """A log fallen at the bunk that came off the inventory stays mapped, left, when a view
        misses it: later loads hide it, and nothing takes it away (the crane does not grasp there).
        Yard seeds 216 and 219 lost one leaning on the bunk from view, dropped it as gone and ended
        "area clear" over it. One seen once under the bunk may be a phantom and goes as before."""
        return e.left_reason == LEANING_ON_BUNK or (e.left_reason == UNDER_BUNK and e.seen >= 2)

    def seen_times(self) -> tuple[np.ndarray, np.ndarray]:
        """A copy of when each ground point (the area's, then the bunk's surroundings) was last seen."""
        return self.sectors.point_seen.copy(), self.watch_seen.copy()

    def last_seen(self, xy, times: tuple[np.ndarray, np.ndarray], within: float = 0.5) -> float:
        """When the ground point nearest `xy` was last seen, by `times` (seen_times); -inf: never,
        NaN: no ground point within `within` m."""
        pts = np.vstack([self.points[:, :2], self.watch_points[:, :2]])
        gap = np.linalg.norm(pts - np.asarray(xy, float)[:2], axis=1)
        k = int(np.argmin(gap))
        return float(np.concatenate(times)[k]) if gap[k] <= within else math.nan

    def was_mapped_near(self, xy) -> bool:
        """A log left the map unseen within match distance of `xy` before (one seen there again
        is most likely the same log)."""
        return any(float(np.linalg.norm(g - np.asarray(xy, float)[:2])) <= self.match_m for g in self.gone_xy)

    def grasped_at(self, xy, pile_ids: list[int], now: float, held: int = 0) -> None:
        """A grasp was made at xy that took `held` logs: that sector changed, and the pile's logs
        must be seen again. Where no look can see them (behind the loaded bunk), the `held` nearest
        the grasp leave the map now: no view would ever miss them."""
        self._changed(xy, now)
        self.grasps.append((np.asarray(xy, float)[:2], now))
        self.just_grasped = {i for i in pile_ids if i in self.entries}
        unseen = sorted((e for i in self.just_grasped if self.hidden_from_every_look((e := self.entries[i]).xy)),
                        key=lambda e: float(np.linalg.norm(e.xy - np.asarray(xy, float)[:2])))
        for e in unseen[:held]:
            del self.entries[e.id]
            self.just_grasped.discard(e.id)

    def grasps_unseen_since(self) -> list[np.ndarray]:
        """Where the crane grasped ground that no look has seen since and none can see now (behind
        the loaded bunk): what lies there is not known. Yard seed 911: a thin log under a pile
        behind the bunk was never mapped; the pile went in one load, the loaded bunk hid its
        ground, and the job said "area clear" over the log."""
        out = []
        for xy, t in self.grasps:
            i = int(np.argmin(np.linalg.norm(self.points[:, :2] - xy, axis=1)))
            if self.sectors.hidden[i] and self.sectors.point_seen[i] <= t:
                out.append(xy)
        return out

    def leave(self, entry: MapLog, reason: str) -> None:
        entry.left_reason = reason

    def _changed(self, where, now: float) -> None:
        if hasattr(where, "pose"):
            where = (where.pose.position.x, where.pose.position.y)
        self.sectors.changed[self.sectors.of(where)] = now

    def _add(self, log, changed_at: float) -> MapLog:
        e = MapLog(self.next_id, self._with_id(log, self.next_id))
        e.left_reason = reach_problem(e.point, e.log.yaw)
        self.entries[e.id] = e
        self.next_id += 1
        self._changed(e.xy, changed_at)
        return e

    @staticmethod
    def _with_id(log, eid: int):
        return codec.msgtype("loader_msgs/msg/Log")(
            id=eid, pose=log.pose, roll=log.roll, pitch=log.pitch, yaw=log.yaw, length=log.length,
            diameter=log.diameter, confidence=log.confidence, visible_fraction=log.visible_fraction)

    # --- out
    def message(self, now: float, frame_id: str = frames.BASE):
        left = self.left()
        return codec.msgtype("loader_msgs/msg/YardMap")(
            header=codec.header(now, frame_id), logs=[e.log for e in self.targets()],
            left=[e.log for e in left], left_reasons=[e.left_reason for e in left],
            sector_bearings=self.sectors.centres.astype(np.float64),
            sector_seen=np.where(np.isfinite(seen := self.sectors.seen()), seen, -1.0).astype(np.float64),
            sector_clear=np.asarray(self.sector_clear(), dtype=bool),
            area_clear=self.area_clear())

    def left_report(self) -> list[str]:
        """One line per log left in the yard: where and why."""
        out = []
        for e in self.left():
            r = math.hypot(e.xy[0] - desc.DH_TABLE[0].a, e.xy[1])
            out.append(f"log {e.id} at ({e.xy[0]:.1f}, {e.xy[1]:.1f}), {r:.1f} m out: {e.left_reason}"
                       + (f" ({MOVED_OUT})" if e.put_out_of_reach else ""))
        return out
