"""Where a loading cycle's time goes: the coordinator's states and the trajectory service's motion
phases, on the simulated clock, cut into the phases an operator would name (issue 16).

    phases = cycle_phases(events, statuses)      # [{"cycle": 3, "perceive": 4.1, "plan": 2.0, ...}]
    table = phase_statistics(phases)             # {"perceive": {"mean": .., "median": ..}, ...}

Each mark (a state entered, a motion phase started) opens an interval that the next mark closes;
the interval goes to the mark's phase and to the cycle of the last event before it. Planning is
what the crane waits for: clustering, rendering and grasp inference, and the time from a motion
request to its first motion phase (the trajectory service planning). `verify` is the turn to the
grapple camera and the count; `carry` the transfer and the lowering over the bunk.
"""
from __future__ import annotations

import bisect
import math
from typing import Iterable

import numpy as np

from crane.kinematics import dh_forward
from schemas import codec

PHASES = ("perceive", "plan", "approach", "descend", "close", "creep", "lift", "verify", "carry",
          "release", "return")
STATE_PHASE = {"home": "return", "look": "perceive", "perceive": "perceive", "cluster": "plan",
               "render": "plan", "grasp": "plan", "execute": "plan", "verify": "verify",
               "unload": "plan", "release": "release", "tally": "plan", "decide": "plan"}
MOTION_PHASE = {"look": "perceive", "above_target": "approach", "descend": "descend", "close": "close",
                "press": "close", "creep": "creep", "lift": "lift", "face": "verify", "transfer": "carry",
                "lower": "carry", "open": "release", "return": "return"}


def _marks(events: Iterable, statuses: Iterable) -> list[tuple[float, int, object, str | None]]:
    """(time, order, event or None, phase or None) sorted; None phase: nothing is timed from here."""
    marks = []
    for e in events:
        marks.append((codec.seconds(e.header.stamp), 0, e, STATE_PHASE.get(e.to_state)))
    for s in statuses:
        if s.state == "running" and s.phase in MOTION_PHASE:
            marks.append((codec.seconds(s.header.stamp), 1, None, MOTION_PHASE[s.phase]))
    marks.sort(key=lambda m: (m[0], m[1]))
    return marks


def cycle_phases(events: list, statuses: list) -> list[dict]:
    """Seconds per phase for each cycle that reached a grasp (sim time), in cycle order."""
    per_cycle: dict[int, dict[str, float]] = {}
    cycle = 0
    grasped: set[int] = set()
    marks = _marks(events, statuses)
    for (t, _, event, phase), (t_next, *_) in zip(marks, marks[1:]):
        if event is not None:
            cycle = int(event.cycle)
            if event.to_state == "execute":
                grasped.add(cycle)
        if phase is None or cycle == 0:
            continue
        row = per_cycle.setdefault(cycle, dict.fromkeys(PHASES, 0.0))
        row[phase] += max(0.0, t_next - t)
    return [{"cycle": c, **{p: round(v, 2) for p, v in row.items()}, "total": round(sum(row.values()), 2)}
            for c, row in sorted(per_cycle.items()) if c in grasped]


def phase_statistics(phases: list[dict]) -> dict[str, dict[str, float]]:
    """Mean and median of each phase (and the total) over the cycles."""
    out = {}
    for name in (*PHASES, "total"):
        values = np.array([row[name] for row in phases], float)
        out[name] = ({"mean": round(float(values.mean()), 2), "median": round(float(np.median(values)), 2)}
                     if len(values) else {"mean": None, "median": None})
    return out


SWING_AT = {"descend": "approach", "open": "release"}   # a motion phase starting: where swing is read
SWING_WINDOW_S = 1.0


def grapple_tilt(joints: dict[str, float]) -> float:
    """The grapple's tilt from plumb (rad): the angle between frame 7's z axis and the
    vertical, by forward kinematics of every joint (missing ones 0). Not the passive joints'
    angles themselves, which are zero with frame 7 square to the telescope: with the boom
    raised 0.6 rad at home, the grapple hangs plumb at a pitch of 0.6 rad."""
    z7 = dh_forward(joints)[-1][:3, 2]
    return float(math.acos(float(np.clip(-z7[2], -1.0, 1.0))))


def tilt_samples(joints: list, passive=("grapple_pitch", "grapple_roll")) -> list[tuple[float, float]]:
    """(stamp, grapple_tilt) of the grapple in time order (plant truth,
    sim_truth_joints with the passive joints; rad)."""
    samples = []
    for m in joints:
        names = list(m.name)
        if all(p in names for p in passive):
            samples.append((codec.seconds(m.header.stamp),
                            grapple_tilt(dict(zip(names, map(float, m.position))))))
    return sorted(samples)


def swing_amplitudes(statuses: list, joints: list, passive=("grapple_pitch", "grapple_roll")) -> dict[str, list[float]]:
    """The grapple's swing where it matters: as the descent onto a pile begins (the end of the
    approach) and as the tongs open over the bunk. Swing = the grapple's largest tilt from
    plumb (grapple_tilt) over the SWING_WINDOW_S before (plant truth, sim_truth_joints; rad)."""
    samples = tilt_samples(joints, passive)
    times = np.array([t for t, _ in samples])
    tilts = np.array([v for _, v in samples])
    out: dict[str, list[float]] = {name: [] for name in SWING_AT.values()}
    for s in statuses:
        where = SWING_AT.get(s.phase)
        if where is None or s.state != "running" or not len(times):
            continue
        t = codec.seconds(s.header.stamp)
        window = tilts[(times > t - SWING_WINDOW_S) & (times <= t)]
        if len(window):
            out[where].append(round(float(window.max()), 4))
    return out


def swing_statistics(amplitudes: dict[str, list[float]]) -> dict[str, dict]:
    return {where: ({"median_deg": round(float(np.degrees(np.median(v))), 2),
                     "max_deg": round(float(np.degrees(np.max(v))), 2), "n": len(v)} if v else {"n": 0})
            for where, v in amplitudes.items()}


def running_phases(statuses: list) -> list[tuple[float, str, str]]:
    """(stamp, action, phase) of each motion phase as it began, in time order."""
    return sorted((codec.seconds(s.header.stamp), s.action, s.phase) for s in statuses if s.state == "running")


def phase_at(phases: list[tuple[float, str, str]], t: float) -> tuple[str, str]:
    """The (action, phase) running at `t` (running_phases); ("", "") before the first."""
    i = bisect.bisect_right([ts for ts, _, _ in phases], t)
    return phases[i - 1][1:] if i else ("", "")


# Phases of a grasp in which the tongs still close on the pile: a log rolling off is no loss.
CLOSING_PHASES = ("above_target", "descend", "close", "press", "creep")


def load_losses(statuses: list, grapples: list, joints: list = (),
                passive=("grapple_pitch", "grapple_roll")) -> list[dict]:
    """Where held logs leave the shut tongs: every fall of the plant's true held count
    (sim_truth_grapple) from the lift on, with the motion action and phase running then
    (motion_status) and the grapple's swing at that moment (deg). Falls while the tongs still
    close on the pile, and in an `open` phase, where the count falls by design, are left out."""
    phases = running_phases(statuses)
    tilts = tilt_samples(joints, passive)
    losses, held = [], None
    for g in sorted(grapples, key=lambda m: codec.seconds(m.header.stamp)):
        t, count = codec.seconds(g.header.stamp), int(g.log_count)
        action, phase = phase_at(phases, t)
        if held is not None and count < held and phase != "open" and not (
                action == "grasp" and phase in CLOSING_PHASES):
            swing = max((v for ts, v in tilts if t - SWING_WINDOW_S < ts <= t), default=float("nan"))
            losses.append({"t": round(t, 2), "action": action, "phase": phase, "held_before": held,
                           "held_after": count, "swing_deg": round(math.degrees(swing), 1)})
        held = count
    return losses


def log_volume_m3(length: float, diameter: float) -> float:
    """A log as a cylinder, m3 (what a buyer pays for, to first order)."""
    return float(np.pi * (0.5 * diameter) ** 2 * length)
