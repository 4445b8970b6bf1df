"""Lay out piles from the slot templates of table43.json, and place them within the crane's reach.

Heights and contacts are solved from the logs' diameters so that every log starts resting on the
ground or on the logs under it (touching, not interpenetrating); physics then only settles them.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from crane import description as crane
from crane.kinematics import wrap_angle

from .model import LogSpec, OperatorChoice, Scene, SceneError

TABLE43_PATH = Path(__file__).with_name("table43.json")
LENGTH_RANGE = (2.5, 2.8)       # thesis 4.1.3
DIAMETER_RANGE = (0.1, 0.3)
CLEARANCE = 0.002               # m left between touching surfaces; gravity closes it


@dataclass(frozen=True)
class Template:
    config: int
    name: str
    description: str
    slots: tuple[dict, ...]
    operator_choice: dict


@lru_cache(maxsize=1)
def templates() -> dict[int, Template]:
    doc = json.loads(TABLE43_PATH.read_text())
    out = {}
    for i, item in enumerate(doc["configurations"]):
        where = f"{TABLE43_PATH}: configurations[{i}]"
        try:
            out[item["config"]] = Template(item["config"], item["name"], item["description"],
                                           tuple(item["slots"]), item["operator_choice"])
        except KeyError as exc:
            raise SceneError(f"{where}.{exc.args[0]}: missing") from None
    return out


def config_number(name_or_number) -> int:
    """1..12 from a number, '3', 'table43_03' or a template name like 'crossed_pair'."""
    table = templates()
    text = str(name_or_number).strip().lower().removeprefix("table43_").removeprefix("config")
    digits = text.split("_", 1)[0]
    if digits.isdigit() and int(digits) in table:
        return int(digits)
    for number, template in table.items():
        if text in (template.name, f"{number:02d}_{template.name}"):
            return number
    raise SceneError(f"unknown Table 4.3 configuration {name_or_number!r}: use 1..12 or one of "
                     f"{[t.name for t in table.values()]}")


@dataclass
class PileLog:
    """A log in the pile frame: centre, yaw and pitch about the pile frame."""
    length: float
    radius: float
    centre: np.ndarray
    yaw: float = 0.0
    pitch: float = 0.0     # rad, positive raises the +x end


def _groove(a: PileLog, b: PileLog, radius: float) -> tuple[float, float]:
    """(across, z) of a log of `radius` resting on parallel logs a and b (upper solution)."""
    pa, pb = a.centre[1:], b.centre[1:]
    ra, rb = a.radius + radius + CLEARANCE, b.radius + radius + CLEARANCE
    gap = float(np.linalg.norm(pb - pa))
    if gap > ra + rb or gap < 1e-9:
        raise SceneError("groove: the two supporting logs are too far apart to carry a log")
    along = (ra**2 - rb**2 + gap**2) / (2 * gap)
    height = math.sqrt(max(ra**2 - along**2, 0.0))
    base = pa + along * (pb - pa) / gap
    normal = np.array([-(pb - pa)[1], (pb - pa)[0]]) / gap
    if normal[1] < 0:
        normal = -normal
    point = base + height * normal
    return float(point[0]), float(point[1])


def _resting_place(logs: list[PileLog], a: PileLog, b: PileLog, radius: float
                   ) -> tuple[float, float]:
    """(across, z) for a log laid on the groove of a and b. When a thin log would fall through
    that groove (or hit a neighbour), it rests instead in the highest free groove of any two
    logs parallel to a, nearest the one asked for."""
    parallel = [log for log in logs if abs(math.sin(log.yaw - a.yaw)) < 1e-6 and log.pitch == 0]
    wanted = 0.5 * (a.centre[1] + b.centre[1])
    candidates = []
    pairs = [(a, b)] + [(p, q) for i, p in enumerate(parallel) for q in parallel[i + 1:]]
    for p, q in pairs:
        try:
            y, z = _groove(p, q, radius)
        except SceneError:
            continue
        clear = all(math.hypot(y - o.centre[1], z - o.centre[2]) >= o.radius + radius
                    for o in parallel)
        # Stable only with the centre between the two supports' centres (else it rolls off).
        lo, hi = sorted((p.centre[1], q.centre[1]))
        margin = 0.1 * (hi - lo)
        if clear and lo + margin < y < hi - margin:
            candidates.append((p is a and q is b, z - abs(y - wanted), y, z))
    if candidates:
        _, _, y, z = max(candidates)
        return y, z
    # Nowhere stable on top: it rolls off the lower support of the pair onto the ground there.
    low, high = sorted((a, b), key=lambda log: log.centre[2])
    side = 1.0 if low.centre[1] >= high.centre[1] else -1.0
    outer = max((o for o in parallel if side * (o.centre[1] - low.centre[1]) >= 0),
                key=lambda o: side * (o.centre[1] + side * o.radius))
    return outer.centre[1] + side * (outer.radius + radius + CLEARANCE), radius + CLEARANCE


def _propped_pitch(support: PileLog, radius: float, contact: float) -> float:
    """Pitch (rad) of a log with its lower end on the ground that crosses `support` at 90 deg,
    `contact` m (horizontally) from its lower end, touching it."""
    needed = radius + support.radius + CLEARANCE

    def distance(p):   # support axis to the log axis, in the side plane
        end_z = radius * math.cos(p)
        return contact * math.sin(p) - (support.centre[2] - end_z) * math.cos(p)

    lo, hi = 0.0, 1.2
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if distance(mid) < needed:
            lo = mid
        else:
            hi = mid
    return hi


def _slot_log(slot: dict, logs: list[PileLog], length: float, radius: float, where: str) -> PileLog:
    support = slot.get("support", "ground")
    yaw = float(slot.get("yaw", 0.0))
    along = float(slot.get("along", 0.0))
    across = float(slot.get("across", 0.0))
    try:
        if support == "ground":
            shift = {"centre": 0.0, "start": 0.5 * length, "end": -0.5 * length}[
                slot.get("anchor", "centre")]
            centre = np.array([along + shift * math.cos(yaw), across + shift * math.sin(yaw),
                               radius + CLEARANCE])
            return PileLog(length, radius, centre, yaw)
        if support == "beside":
            other = logs[slot["of"]]
            side = 1.0 if slot.get("side", 1) > 0 else -1.0
            offset = side * (other.radius + radius + CLEARANCE)
            normal = np.array([-math.sin(other.yaw), math.cos(other.yaw)])
            xy = other.centre[:2] + offset * normal + along * np.array(
                [math.cos(other.yaw), math.sin(other.yaw)])
            return PileLog(length, radius, np.array([*xy, radius + CLEARANCE]), other.yaw)
        if support == "groove":
            a, b = (logs[i] for i in slot["between"])
            y, z = _resting_place(logs, a, b, radius)
            x = 0.5 * (a.centre[0] + b.centre[0]) + along
            return PileLog(length, radius, np.array([x, y, z]), a.yaw)
        if support == "across":
            under = [logs[i] for i in slot["on"]]
            z = max(u.centre[2] + u.radius for u in under) + radius + CLEARANCE
            x = float(np.mean([u.centre[0] for u in under])) + along
            y = float(np.mean([u.centre[1] for u in under])) + across
            return PileLog(length, radius, np.array([x, y, z]), yaw)
        if support == "propped":
            under = logs[slot["on"]]
            contact = float(slot["contact"])
            pitch = _propped_pitch(under, radius, contact)
            direction = under.yaw + math.pi / 2
            heading = np.array([math.cos(direction), math.sin(direction)])
            crossing = under.centre[:2] + along * np.array([math.cos(under.yaw),
                                                            math.sin(under.yaw)])
            end_xy = crossing - contact * heading
            end = np.array([*end_xy, radius * math.cos(pitch) + CLEARANCE])
            centre = end + 0.5 * length * np.array([*(math.cos(pitch) * heading),
                                                    math.sin(pitch)])
            return PileLog(length, radius, centre, direction, pitch)
    except (KeyError, IndexError, TypeError) as exc:
        raise SceneError(f"{where}: bad slot {slot}: {type(exc).__name__} {exc}") from None
    raise SceneError(f"{where}.support: unknown support {support!r}")


def lay_out(template: Template, dims: list[tuple[float, float]]) -> list[PileLog]:
    """Pile-frame logs for a template; dims[k] = (length, diameter) of the log in slot k.
    The pile frame is then centred on the mean of the log centres."""
    logs: list[PileLog] = []
    for k, (slot, (length, diameter)) in enumerate(zip(template.slots, dims)):
        where = f"{TABLE43_PATH}: config {template.config} slots[{k}]"
        logs.append(_slot_log(slot, logs, length, 0.5 * diameter, where))
    mean = np.mean([log.centre[:2] for log in logs], axis=0)
    for log in logs:
        log.centre[:2] -= mean
    return logs


def pile_extent(logs: list[PileLog]) -> float:
    """Radius (m, horizontal) around the pile origin that holds every log end."""
    extent = 0.0
    for log in logs:
        half = 0.5 * log.length * math.cos(log.pitch)
        for sign in (-1, 1):
            end = log.centre[:2] + sign * half * np.array([math.cos(log.yaw), math.sin(log.yaw)])
            extent = max(extent, float(np.linalg.norm(end)) + log.radius)
    return extent


def place(logs: list[PileLog], x: float, y: float, yaw: float, ids: list[int],
          pile: int | None = None) -> list[LogSpec]:
    """Base-frame LogSpecs of a pile put at (x, y) turned by yaw."""
    c, s = math.cos(yaw), math.sin(yaw)
    out = []
    for log, log_id in zip(logs, ids):
        px = x + c * log.centre[0] - s * log.centre[1]
        py = y + s * log.centre[0] + c * log.centre[1]
        log_yaw = wrap_angle(log.yaw + yaw)
        # Ry(pitch) turns x down for positive pitch (eq. 3.2), so a raised +x end is -pitch.
        out.append(LogSpec(log_id, log.length, 2 * log.radius, (px, py, float(log.centre[2])),
                           (0.0, -log.pitch, log_yaw), pile))
    return out


def log_ends(log: LogSpec) -> np.ndarray:
    """(2, 3) end-centre points of a log."""
    roll, pitch, yaw = log.rpy
    axis = np.array([math.cos(yaw) * math.cos(pitch), math.sin(yaw) * math.cos(pitch),
                     -math.sin(pitch)])
    centre = np.asarray(log.position)
    return np.stack([centre - 0.5 * log.length * axis, centre + 0.5 * log.length * axis])


def within_reach(logs: list[LogSpec], radius=(2.6, 6.6), end_slack: float = 0.6) -> bool:
    """Every log centre inside the reachable ring (from the slew axis) and the slew range, and
    its ends no more than `end_slack` outside the ring (grasps are made near the centre)."""
    lo, hi = crane.JOINT_LIMITS["slew"]
    axis_x = crane.DH_TABLE[0].a
    for log in logs:
        for point, slack in [(log.position, 0.0)] + [(end, end_slack) for end in log_ends(log)]:
            r = math.hypot(point[0] - axis_x, point[1])
            bearing = math.atan2(point[1], point[0] - axis_x)
            if not radius[0] - slack <= r <= radius[1] + slack:
                return False
            if not lo + 0.1 <= bearing <= hi - 0.1:
                return False
    return True


def clear_of_bunk(logs: list[LogSpec], margin: float = 0.6) -> bool:
    b = crane.BUNK
    x0, x1 = b.centre[0] - 0.5 * b.length - margin, b.centre[0] + 0.5 * b.length + margin
    y0, y1 = b.centre[1] - 0.5 * b.width - margin, b.centre[1] + 0.5 * b.width + margin
    for log in logs:
        ends = log_ends(log)
        for t in np.linspace(0, 1, 9):
            px, py = (1 - t) * ends[0][:2] + t * ends[1][:2]
            if x0 <= px <= x1 and y0 <= py <= y1:
                return False
    return True


def table43_scene(config, attempt: int = 0, seed: int = 0) -> Scene:
    """Configuration `config` of Table 4.3 for one attempt (thesis 4.3 randomisation).

    The physical logs (lengths 2.5-2.8 m, diameters 0.1-0.3 m) are drawn once per (config, seed);
    attempt k assigns log i to slot (i + k) mod n, so positions cycle between attempts; the pile
    goes to a random place and orientation within reach, drawn per (config, seed, attempt).
    """
    number = config_number(config)
    template = templates()[number]
    n = len(template.slots)
    log_rng = np.random.default_rng([seed, number])
    lengths = log_rng.uniform(*LENGTH_RANGE, n)
    diameters = log_rng.uniform(*DIAMETER_RANGE, n)
    slot_to_log = [(slot + attempt) % n for slot in range(n)]
    dims = [(lengths[i], diameters[i]) for i in slot_to_log]
    pile = lay_out(template, dims)
    place_rng = np.random.default_rng([seed, number, attempt, 1])
    for _ in range(1000):
        radius = place_rng.uniform(*crane.WORKING_AREA_RADIUS)
        bearing = place_rng.uniform(*crane.WORKING_AREA_BEARING)
        yaw = place_rng.uniform(-math.pi, math.pi)
        x, y = radius * math.cos(bearing), radius * math.sin(bearing)
        logs = place(pile, x, y, yaw, slot_to_log)
        if within_reach(logs) and clear_of_bunk(logs):
            break
    else:
        raise SceneError(f"config {number}: found no placement within reach")
    logs = sorted(logs, key=lambda log: log.id)
    choice = template.operator_choice
    if "nearest_of" in choice:
        candidates = [slot_to_log[s] for s in choice["nearest_of"]]
        nearest = min(candidates, key=lambda i: math.hypot(*next(
            log.position[:2] for log in logs if log.id == i)))
        target_ids = (nearest,)
    else:
        target_ids = tuple(sorted(slot_to_log[s] for s in choice["slots"]))
    operator = OperatorChoice(target_ids, choice["grasp"],
                              int(choice.get("expected_count", len(target_ids))))
    return Scene(f"table43_{number:02d}_{template.name}", tuple(logs), template.description,
                 f"table43 config {number} attempt {attempt} seed {seed}", operator,
                 {"config": number, "attempt": attempt, "seed": seed})
