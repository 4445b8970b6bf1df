"""The rules that judge the chapter 4 grasping evaluations from the simulator's truth (pure:
no stack, no I/O); sim/eval_loading.py runs the evaluations, sim/loading_tables.py writes them up.
The rules are in eval_loading's docstring."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

GROUND_CONTACT_M = 0.03
MA_DEG = 30.0
SE_MATCH_M = 0.6
SE_CENTROID_M = 0.25
SE_YAW_DEG = 15.0
SE_LENGTH_M = 0.5
F_LATERAL_SLACK_M = 0.05

# --- geometry of the judgement (pure) ----------------------------------------------------------

@dataclass(frozen=True)
class TrueLog:
    id: int
    centre: tuple[float, float, float]
    yaw: float
    pitch: float
    length: float
    diameter: float

    @property
    def axis(self) -> np.ndarray:
        return np.array([math.cos(self.yaw) * math.cos(self.pitch),
                         math.sin(self.yaw) * math.cos(self.pitch), -math.sin(self.pitch)])

    def ends(self) -> np.ndarray:
        c = np.asarray(self.centre)
        return np.stack([c - 0.5 * self.length * self.axis, c + 0.5 * self.length * self.axis])


def true_log_from_msg(log) -> TrueLog:
    p = log.pose.position
    return TrueLog(int(log.id), (p.x, p.y, p.z), float(log.yaw), float(log.pitch), float(log.length),
                   float(log.diameter))


def axis_angle_deg(a: float, b: float) -> float:
    """Angle between two undirected axes given by their yaws, 0..90 degrees."""
    return abs(math.degrees(math.remainder(a - b, math.pi)))


def grasp_offsets(log: TrueLog, point) -> tuple[float, float]:
    """(along, lateral): the grasp point relative to the log's centre in the ground plane, m."""
    axis = np.array([math.cos(log.yaw), math.sin(log.yaw)])
    d = np.asarray(point[:2], float) - np.asarray(log.centre[:2])
    along = float(d @ axis)
    return along, float(abs(d[0] * axis[1] - d[1] * axis[0]))


def lowest_point(log: TrueLog) -> float:
    """Height of a log's lowest surface point, m."""
    horizontal = math.sqrt(max(0.0, 1.0 - log.axis[2] ** 2))
    return float(np.min(log.ends()[:, 2]) - 0.5 * log.diameter * horizontal)


def _segment_closest(p0, p1, q0, q1) -> tuple[np.ndarray, np.ndarray]:
    """Closest points of segments p0-p1 and q0-q1 (clamped, sampled finely enough here)."""
    ts = np.linspace(0.0, 1.0, 41)
    ps = p0 + ts[:, None] * (p1 - p0)
    qs = q0 + ts[:, None] * (q1 - q0)
    d = np.linalg.norm(ps[:, None, :] - qs[None, :, :], axis=2)
    i, j = np.unravel_index(int(np.argmin(d)), d.shape)
    return ps[i], qs[j]


def lies_under(log: TrueLog, other: TrueLog, slack: float = 0.04) -> bool:
    """Whether `other` rests on `log` (touching, and above it where they touch)."""
    a, b = _segment_closest(*log.ends(), *other.ends())
    touching = np.linalg.norm(a - b) <= 0.5 * (log.diameter + other.diameter) + slack
    return bool(touching and b[2] > a[2] + 0.25 * min(log.diameter, other.diameter))


def estimate_errors(truth: TrueLog, estimates: list[TrueLog]) -> list[str]:
    """Why the estimate of a true log is off (empty when within tolerance)."""
    if not estimates:
        return [f"log {truth.id} missed"]
    dist = [float(np.linalg.norm(np.subtract(e.centre[:2], truth.centre[:2]))) for e in estimates]
    best = estimates[int(np.argmin(dist))]
    if min(dist) > SE_MATCH_M:
        return [f"log {truth.id} missed (nearest estimate {min(dist):.2f} m)"]
    errors = []
    if min(dist) > SE_CENTROID_M:
        errors.append(f"log {truth.id} centroid off {min(dist):.2f} m")
    if axis_angle_deg(best.yaw, truth.yaw) > SE_YAW_DEG:
        errors.append(f"log {truth.id} yaw off {axis_angle_deg(best.yaw, truth.yaw):.0f} deg")
    if abs(best.length - truth.length) > SE_LENGTH_M:
        errors.append(f"log {truth.id} length off {best.length - truth.length:+.2f} m")
    return errors


@dataclass
class Verdict:
    success: bool
    category: str            # O | NI | SE | MA | F
    reasons: list[str] = field(default_factory=list)


def judge_attempt(before: list[TrueLog], after: list[TrueLog], held_ids: list[int],
                  grasp_point, grasp_yaw: float, estimates: list[TrueLog]) -> Verdict:
    """Thesis 4.3 success and optimal / sub-optimal category of one attempt (rules in __doc__)."""
    after_by_id = {l.id: l for l in after}
    held = [after_by_id[i] for i in held_ids if i in after_by_id]
    if not held:
        return Verdict(False, "F", ["no log held after the lift"])
    low = min(lowest_point(l) for l in held)
    if low <= GROUND_CONTACT_M:
        return Verdict(False, "F", [f"a held log touches the ground (lowest point {low:.2f} m)"])
    before_by_id = {l.id: l for l in before}
    grasped = [before_by_id[i] for i in held_ids if i in before_by_id]
    reference = min(grasped, key=lambda l: math.hypot(*grasp_offsets(l, grasp_point)))
    along, _ = grasp_offsets(reference, grasp_point)
    reasons = []
    if abs(along) > 0.25 * reference.length:
        reasons.append(f"NI: grasp {abs(along):.2f} m from the centre of log {reference.id} "
                       f"(length {reference.length:.2f} m), nearer an end")
    for g in grasped:
        for other in before:
            if other.id not in held_ids and lies_under(g, other):
                reasons.append(f"NI: grasped log {g.id} lay under log {other.id}")
    angle = axis_angle_deg(grasp_yaw, reference.yaw)
    if angle > MA_DEG:
        reasons.append(f"MA: grapple yaw {angle:.0f} deg from log {reference.id}'s axis")
    if not reasons:
        return Verdict(True, "O", [])
    se = [e for g in grasped for e in estimate_errors(g, estimates)]
    if se:
        return Verdict(True, "SE", se + reasons)
    return Verdict(True, "NI" if any(r.startswith("NI") for r in reasons) else "MA", reasons)


def classify_plan(log: TrueLog, grasp_point, grasp_yaw: float) -> tuple[str, str]:
    """Table 4.11 class (O / NI / F) and the 4.5.2 sub-case of one grasp plan on a single log."""
    along, lateral = grasp_offsets(log, grasp_point)
    angle = axis_angle_deg(grasp_yaw, log.yaw)
    if lateral > 0.5 * log.diameter + F_LATERAL_SLACK_M or abs(along) > 0.5 * log.length:
        return "F", "F-L"
    if angle > 60.0:
        return "F", "F-A"
    if abs(along) > 0.25 * log.length:
        return "NI", "NI-L"
    if angle > 30.0:
        return "NI", "NI-A"
    return "O", "O"


def held_log_ids(before: list[TrueLog], after: list[TrueLog], rise_m: float = 0.5) -> list[int]:
    """Logs lifted with the grapple: their centroid rose more than rise_m since before the grasp
    (the lift takes the grasp centre to 2 m and more; a log knocked onto another rises far less)."""
    before_z = {l.id: l.centre[2] for l in before}
    return [l.id for l in after if l.id in before_z and l.centre[2] - before_z[l.id] > rise_m]
