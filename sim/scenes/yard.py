"""Random yards for the yard benchmark (issue 12): piles anywhere the crane reaches over its whole
slewing range, and in about half of the yards a log or two just out of reach.

A yard holds 2-4 piles, each a random Table 4.3 layout (fresh log dimensions) or a loose heap,
and 8-20 logs in all. A heap's logs are dropped one by one within a 1.5 m wide disc, yaws within
0.5 rad of a common direction; each comes to rest on the ground or on the logs already there
(pitch and a sideways roll solved from capsule geometry), touching but never interpenetrating,
so that the plant only settles them. Pile logs lie 2.6-6.6 m from the slew axis, within the slew
range less 0.1 rad, clear of the bunk and at least 1 m apart (edge to edge, pile to pile); every
one of them is reachable. The out-of-reach logs are single logs on the ground 7.0-8.0 m from the
slew axis, each its own pile. `reachable` is the truth the benchmark scores against.
"""
from __future__ import annotations

import math
from typing import Iterable

import numpy as np

from crane import description as crane
from crane.kinematics import UnreachableError, solve_grasp_ik

from .layout import (CLEARANCE, DIAMETER_RANGE, LENGTH_RANGE, PileLog, Template, clear_of_bunk,
                     lay_out, pile_extent, place, templates, within_reach)
from .model import LogSpec, Scene, SceneError

PILES = (2, 4)                      # per yard, inclusive
LOGS = (8, 20)                      # per yard, inclusive, the out-of-reach logs included
HEAP_LOGS = (3, 7)
HEAP_YAW_SPREAD = 0.5               # rad either side of the heap's common direction
HEAP_DISC_RADIUS = 0.75             # m: heap log centres within a 1.5 m wide disc
HEAP_MAX_PITCH = 0.45               # rad: a 2.5 m log with one end on the ground and one on a
                                    # 0.5 m high heap; steeper logs start resting on the cap
HEAP_ROLL_STEP = 0.02               # m sideways per step of a log rolling into a groove
HEAP_MAX_ROLL = 1.0                 # m: a log rolls no further than this
HEAP_ROLL_MIN_DROP = 0.001          # m per step: flatter is level (a 3 deg slope, which the
                                    # plant's rolling friction holds; above the solver's 0.5 mm)
PILE_RADIUS = (2.6, 6.6)            # m from the slew axis to the pile logs' centres
OUT_OF_REACH_RADIUS = (7.0, 8.0)    # beyond the ~6.95 m solve_grasp_ik reaches on the ground
SLEW_MARGIN = 0.1                   # rad kept inside the slew limits
MIN_GAP = 1.0                       # m between piles, edge to edge
SLEW_AXIS_X = crane.DH_TABLE[0].a


def random_yard(seed: int) -> Scene:
    """The yard of `seed` (the same scene for the same seed); each log's `pile` names its pile."""
    rng = np.random.default_rng([seed, 12])
    for _ in range(100):    # a crowded draw is redrawn whole rather than squeezed
        layouts, kinds, out_of_reach = _draw_contents(rng)
        logs = _place_yard(rng, layouts, out_of_reach)
        if logs is not None:
            break
    else:
        raise SceneError(f"yard seed {seed}: found no room for the piles")
    return Scene(f"yard_{seed}", tuple(logs),
                 f"{len(layouts)} piles ({', '.join(kinds)}) and {out_of_reach} logs out of reach",
                 f"random_yard seed {seed}")


def reachable(position, yaw: float) -> bool:
    """Whether the grapple can close on a log's centroid `position` (base frame) across `yaw`."""
    try:
        solve_grasp_ik(position, yaw)
    except UnreachableError:
        return False
    return True


def reachable_logs(logs: Iterable) -> list[bool]:
    """`reachable` for each log (LogSpecs or the plant's LogStates: anything with position, rpy)."""
    return [reachable(log.position, log.rpy[2]) for log in logs]


def _draw_contents(rng) -> tuple[list[list[PileLog]], list[str], int]:
    """Pile-frame layouts, their kinds and the number of out-of-reach logs, LOGS in all. The
    pile sizes are drawn (and redrawn) before any heap is built: heaps are the slow part."""
    table = templates()
    while True:     # each pile a Table 4.3 template or the size of a heap
        piles = [table[int(rng.choice(list(table)))] if rng.random() < 0.5
                 else int(rng.integers(HEAP_LOGS[0], HEAP_LOGS[1] + 1))
                 for _ in range(int(rng.integers(PILES[0], PILES[1] + 1)))]
        out_of_reach = int(rng.integers(1, 3)) if rng.random() < 0.5 else 0
        sizes = [len(p.slots) if isinstance(p, Template) else p for p in piles]
        if LOGS[0] <= sum(sizes) + out_of_reach <= LOGS[1]:
            break
    layouts = [lay_out(p, _dims(rng, n)) if isinstance(p, Template) else _heap(rng, n)
               for p, n in zip(piles, sizes)]
    kinds = [p.name if isinstance(p, Template) else f"heap of {n}" for p, n in zip(piles, sizes)]
    return layouts, kinds, out_of_reach


def _dims(rng, n: int) -> list[tuple[float, float]]:
    return list(zip(rng.uniform(*LENGTH_RANGE, n), rng.uniform(*DIAMETER_RANGE, n)))


def _heap(rng, n: int) -> list[PileLog]:
    """n logs dropped one by one around a common direction (0 in the pile frame), each resting
    on the ground or on the logs already there; the frame is centred like lay_out's."""
    logs: list[PileLog] = []
    for length, diameter in _dims(rng, n):
        offset = HEAP_DISC_RADIUS * math.sqrt(rng.random())   # uniform over the disc
        direction = rng.uniform(-math.pi, math.pi)
        yaw = rng.uniform(-HEAP_YAW_SPREAD, HEAP_YAW_SPREAD)
        logs.append(_rest(logs, length, 0.5 * diameter, offset * math.cos(direction),
                          offset * math.sin(direction), yaw))
    mean = np.mean([log.centre[:2] for log in logs], axis=0)
    for log in logs:
        log.centre[:2] -= mean
    return logs


def _rest(below: list[PileLog], length: float, radius: float, x: float, y: float,
          yaw: float) -> PileLog:
    """The log dropped at (x, y, yaw) onto `below` and the ground, then rolled sideways downhill
    into the nearest groove (or onto the ground), where gravity would leave it: a log left on
    the crown of another rolls off in the plant."""
    shifts = np.arange(-HEAP_MAX_ROLL, HEAP_MAX_ROLL + 1e-9, HEAP_ROLL_STEP)
    across = np.array([-math.sin(yaw), math.cos(yaw)])
    plan = np.array([x, y]) + shifts[:, None] * across
    heights, pitches = _drop(below, length, radius, plan, yaw)
    i = len(shifts) // 2    # no shift
    while 0 < i < len(shifts) - 1:
        lower = min((i - 1, i + 1), key=lambda j: heights[j])
        if heights[lower] > heights[i] - HEAP_ROLL_MIN_DROP:
            break
        i = lower
    return PileLog(length, radius, np.array([*plan[i], heights[i]]), yaw, float(pitches[i]))


def _drop(below: list[PileLog], length: float, radius: float, xy: np.ndarray, yaw: float
          ) -> tuple[np.ndarray, np.ndarray]:
    """(centre heights, pitches) of the log dropped straight down at each plan position xy[i]
    with `yaw`: the pitch that leaves its centre lowest, found on a coarse grid (flattest among
    equals), then by golden-section search around it (a coarse pitch leaves false hollows that
    the plant's log rolls out of). Clearances are between capsules (conservative for
    cylinders), so it never starts interpenetrating; it starts touching (within CLEARANCE) or
    on the pitch cap."""
    def heights(pitches: np.ndarray) -> np.ndarray:     # pitches (M, K) -> (M, K)
        return _rest_heights(below, length, radius, np.repeat(xy, pitches.shape[1], 0), yaw,
                             pitches.ravel()).reshape(pitches.shape)

    coarse = np.linspace(-HEAP_MAX_PITCH, HEAP_MAX_PITCH, 13)
    grid = np.tile(coarse, (len(xy), 1))
    best = coarse[np.argmin(heights(grid) + 1e-6 * np.abs(grid), axis=1)]
    spacing = coarse[1] - coarse[0]
    a = np.maximum(best - spacing, -HEAP_MAX_PITCH)
    b = np.minimum(best + spacing, HEAP_MAX_PITCH)
    golden = (math.sqrt(5) - 1) / 2
    c, d = b - golden * (b - a), a + golden * (b - a)
    fc, fd = heights(np.column_stack([c, d])).T
    for _ in range(10):     # to 1e-3 rad
        left = fc < fd          # the minimum lies in [a, d]: d becomes c, a new c is probed
        a, b = np.where(left, a, c), np.where(left, d, b)
        new = np.where(left, b - golden * (b - a), a + golden * (b - a))
        f_new = heights(new[:, None])[:, 0]
        c, d, fc, fd = (np.where(left, new, d), np.where(left, c, new),
                        np.where(left, f_new, fd), np.where(left, fc, f_new))
    pitch = 0.5 * (a + b)
    return heights(pitch[:, None])[:, 0], pitch


def _rest_heights(below: list[PileLog], length: float, radius: float, xy: np.ndarray,
                  yaw: float, pitches: np.ndarray) -> np.ndarray:
    """Centre height at which the log at plan position xy[i] with `yaw` and pitches[i], falling
    straight down, first comes within CLEARANCE of the ground or of a log of `below`."""
    axis = np.column_stack([math.cos(yaw) * np.cos(pitches), math.sin(yaw) * np.cos(pitches),
                            np.sin(pitches)])
    half = 0.5 * length * axis
    ground = np.abs(half[:, 2]) + radius * np.cos(pitches) + CLEARANCE
    if not below:
        return ground
    # Every (pose, log below) pair, the falling log at centre height 0.
    n = len(below)
    centres = np.column_stack([xy, np.zeros(len(xy))])
    p0, p1 = np.repeat(centres - half, n, 0), np.repeat(centres + half, n, 0)
    others = np.array([_half_axis(log) for log in below])
    q_centres = np.array([log.centre for log in below])
    q0, q1 = np.tile(q_centres - others, (len(xy), 1)), np.tile(q_centres + others, (len(xy), 1))
    reach = np.tile([log.radius + radius + CLEARANCE for log in below], len(xy))
    # The distance over the fall is convex, least (the plan distance) where the closest plan
    # points are level: the log stops at the upper root of distance = reach above that. Pairs
    # apart in plan never touch.
    flat = np.array([1.0, 1.0, 0.0])
    s, t, plan = _closest_on_segments(*_segment_dots(p0 * flat, p1 * flat, q0 * flat, q1 * flat))
    touch = np.flatnonzero(plan < reach)
    p0, p1, q0, q1, reach = p0[touch], p1[touch], q0[touch], q1[touch], reach[touch]
    lo = (q0 + t[touch, None] * (q1 - q0))[:, 2] - (p0 + s[touch, None] * (p1 - p0))[:, 2]
    top = max(log.centre[2] + abs(other[2]) + log.radius for log, other in zip(below, others))
    hi = np.full_like(lo, top + 0.5 * length + radius + CLEARANCE)
    # Lifting the log by z changes only the dot products with p0 - q0, and those linearly.
    a, b, e, c, f, rr = _segment_dots(p0, p1, q0, q1)
    dc, df, drr = (p1 - p0)[:, 2], (q1 - q0)[:, 2], 2 * (p0 - q0)[:, 2]
    for _ in range(12):     # to 0.5 mm
        z = 0.5 * (lo + hi)
        hit = _closest_on_segments(a, b, e, c + z * dc, f + z * df, rr + z * drr + z * z)[2] < reach
        lo, hi = np.where(hit, z, lo), np.where(hit, hi, z)
    stops = np.full(len(xy) * n, -np.inf)
    stops[touch] = hi
    stops = stops.reshape(len(xy), n)
    return np.maximum(ground, stops.max(axis=1))


def _half_axis(log: PileLog) -> np.ndarray:
    """From a pile-frame log's centre to its +x end centre."""
    return 0.5 * log.length * np.array([math.cos(log.yaw) * math.cos(log.pitch),
                                        math.sin(log.yaw) * math.cos(log.pitch),
                                        math.sin(log.pitch)])


def _segment_dots(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray
                  ) -> tuple[np.ndarray, ...]:
    """The dot products _closest_on_segments needs, for each pair of segments p0[i]-p1[i],
    q0[i]-q1[i] ((N, 3) arrays)."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    return tuple(np.einsum("ij,ij->i", u, v) for u, v in
                 ((d1, d1), (d1, d2), (d2, d2), (d1, r), (d2, r), (r, r)))


def _closest_on_segments(a, b, e, c, f, rr) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(s, t, distance) of the closest points p0 + s d1 and q0 + t d2 of pairs of segments,
    from a = d1.d1, b = d1.d2, e = d2.d2, c = d1.r, f = d2.r, rr = r.r with r = p0 - q0
    (Ericson, Real-Time Collision Detection 5.1.9)."""
    denom = a * e - b * b
    parallel = denom < 1e-12
    s = np.where(parallel, 0.0, _unit((b * f - c * e) / np.where(parallel, 1.0, denom)))
    t = (b * s + f) / e
    s = np.where(t < 0.0, _unit(-c / a), np.where(t > 1.0, _unit((b - c) / a), s))
    t = _unit(t)
    squared = rr + s * s * a + t * t * e + 2 * s * c - 2 * t * f - 2 * s * t * b
    return s, t, np.sqrt(np.maximum(squared, 0.0))


def _unit(x: np.ndarray) -> np.ndarray:
    """x clamped to [0, 1] (np.clip costs more than the arithmetic on these small arrays)."""
    return np.minimum(np.maximum(x, 0.0), 1.0)


def _place_yard(rng, layouts: list[list[PileLog]], out_of_reach: int) -> list[LogSpec] | None:
    """Base-frame logs of every pile and the out-of-reach logs, or None when one finds no room."""
    sites: list[tuple[float, float, float]] = []     # x, y, extent of each placed pile
    logs: list[LogSpec] = []
    singles = [[PileLog(length, 0.5 * diameter, np.array([0.0, 0.0, 0.5 * diameter + CLEARANCE]))]
               for length, diameter in _dims(rng, out_of_reach)]
    for pile, layout in enumerate(layouts + singles):
        in_reach = pile < len(layouts)
        extent = pile_extent(layout)
        ids = list(range(len(logs), len(logs) + len(layout)))
        for _ in range(200):
            x, y = _site(rng, PILE_RADIUS if in_reach else OUT_OF_REACH_RADIUS)
            if any(math.hypot(x - sx, y - sy) < extent + se + MIN_GAP for sx, sy, se in sites):
                continue
            candidate = place(layout, x, y, rng.uniform(-math.pi, math.pi), ids, pile)
            if clear_of_bunk(candidate) and _fits(candidate, in_reach):
                break
        else:
            return None
        sites.append((x, y, extent))
        logs.extend(candidate)
    return logs


def _site(rng, radius: tuple[float, float]) -> tuple[float, float]:
    """A point uniform over the ring `radius` about the slew axis, within the slew range."""
    lo, hi = crane.JOINT_LIMITS["slew"]
    bearing = rng.uniform(lo + SLEW_MARGIN, hi - SLEW_MARGIN)
    r = math.sqrt(rng.uniform(radius[0] ** 2, radius[1] ** 2))
    return SLEW_AXIS_X + r * math.cos(bearing), r * math.sin(bearing)


def _fits(logs: list[LogSpec], in_reach: bool) -> bool:
    """A pile lies within reach with every log graspable; an out-of-reach log is not graspable."""
    if in_reach:
        return within_reach(logs, PILE_RADIUS) and all(reachable_logs(logs))
    return not any(reachable_logs(logs))
