"""Scenes as data: the JSON format, a strict loader, and the writer.

A scene file:
    {"name": "table43_03_crossed_pair",              # required, non-empty
     "description": "...",                            # optional
     "source": "table43 config 3 attempt 0 seed 0",   # optional: how it was made
     "logs": [{"id": 0, "length": 2.62, "diameter": 0.21,
               "position": [x, y, z],                 # centroid, base frame, metres
               "rpy": [roll, pitch, yaw],             # eq. 3.2: R = Rz(yaw) Ry(pitch) Rx(roll)
               "pile": 0}],                           # optional: which pile (clustering truth)
     "operator_choice": {"log_ids": [1], "grasp": "...", "expected_count": 1}}   # optional
Anything else (an unknown field, a wrong type, a value out of range) is a SceneError naming the
file and the field.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

MAX_LOG_ID = 999          # ids above are reserved for the crane and the bunk in segmentation
LENGTH_RANGE = (0.3, 12.0)
DIAMETER_RANGE = (0.03, 1.2)
POSITION_LIMIT = 50.0     # m from the base in x and y
Z_RANGE = (0.0, 6.0)


class SceneError(ValueError):
    """A scene that does not follow the format; the message names the file and field."""


@dataclass(frozen=True)
class LogSpec:
    id: int
    length: float
    diameter: float
    position: tuple[float, float, float]
    rpy: tuple[float, float, float]
    pile: int | None = None

    @property
    def radius(self) -> float:
        return 0.5 * self.diameter


@dataclass(frozen=True)
class OperatorChoice:
    log_ids: tuple[int, ...]
    grasp: str
    expected_count: int


@dataclass(frozen=True)
class Scene:
    name: str
    logs: tuple[LogSpec, ...]
    description: str = ""
    source: str = ""
    operator_choice: OperatorChoice | None = None
    meta: dict = field(default_factory=dict, compare=False)

    def log(self, log_id: int) -> LogSpec:
        for log in self.logs:
            if log.id == log_id:
                return log
        raise KeyError(f"scene {self.name!r} has no log {log_id}")


def _fail(where: str, message: str):
    raise SceneError(f"{where}: {message}")


def _number(value: Any, where: str, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        _fail(where, f"must be a number, got {type(value).__name__} {value!r}")
    if not math.isfinite(value) or not lo <= value <= hi:
        _fail(where, f"must be within [{lo}, {hi}], got {value!r}")
    return float(value)


def _integer(value: Any, where: str, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        _fail(where, f"must be an integer, got {type(value).__name__} {value!r}")
    if not lo <= value <= hi:
        _fail(where, f"must be within [{lo}, {hi}], got {value}")
    return value


def _string(value: Any, where: str, required: bool = False) -> str:
    if not isinstance(value, str):
        _fail(where, f"must be a string, got {type(value).__name__}")
    if required and not value.strip():
        _fail(where, "must not be empty")
    return value


def _triple(value: Any, where: str, limits) -> tuple[float, float, float]:
    if not isinstance(value, list) or len(value) != 3:
        _fail(where, f"must be a list of 3 numbers, got {value!r}")
    return tuple(_number(v, f"{where}[{i}]", *lim) for i, (v, lim) in enumerate(zip(value, limits)))


def _check_keys(obj: Any, where: str, required: set[str], optional: set[str]) -> None:
    if not isinstance(obj, dict):
        _fail(where, f"must be an object, got {type(obj).__name__}")
    missing = sorted(required - obj.keys())
    if missing:
        _fail(f"{where}.{missing[0]}", "missing")
    unknown = sorted(obj.keys() - required - optional)
    if unknown:
        _fail(f"{where}.{unknown[0]}", f"unknown field (allowed: {sorted(required | optional)})")


def _log(obj: Any, where: str) -> LogSpec:
    _check_keys(obj, where, {"id", "length", "diameter", "position", "rpy"}, {"pile"})
    position_limits = [(-POSITION_LIMIT, POSITION_LIMIT)] * 2 + [Z_RANGE]
    spec = LogSpec(
        id=_integer(obj["id"], f"{where}.id", 0, MAX_LOG_ID),
        length=_number(obj["length"], f"{where}.length", *LENGTH_RANGE),
        diameter=_number(obj["diameter"], f"{where}.diameter", *DIAMETER_RANGE),
        position=_triple(obj["position"], f"{where}.position", position_limits),
        rpy=_triple(obj["rpy"], f"{where}.rpy", [(-2 * math.pi, 2 * math.pi)] * 3),
        pile=None if obj.get("pile") is None else _integer(obj["pile"], f"{where}.pile", 0, 999),
    )
    if spec.length < spec.diameter:
        _fail(f"{where}.length", f"shorter ({spec.length}) than the diameter ({spec.diameter})")
    return spec


def scene_from_dict(doc: Any, source: str = "scene") -> Scene:
    """Validate a parsed scene document; SceneError names `source` and the offending field."""
    _check_keys(doc, source, {"name", "logs"}, {"description", "source", "operator_choice"})
    name = _string(doc["name"], f"{source}.name", required=True)
    if not isinstance(doc["logs"], list):
        _fail(f"{source}.logs", "must be a list")
    logs = tuple(_log(item, f"{source}.logs[{i}]") for i, item in enumerate(doc["logs"]))
    ids = [log.id for log in logs]
    for i, log_id in enumerate(ids):
        if log_id in ids[:i]:
            _fail(f"{source}.logs[{i}].id", f"duplicate id {log_id}")
    choice = None
    if doc.get("operator_choice") is not None:
        where = f"{source}.operator_choice"
        obj = doc["operator_choice"]
        _check_keys(obj, where, {"log_ids", "grasp"}, {"expected_count"})
        if not isinstance(obj["log_ids"], list) or not obj["log_ids"]:
            _fail(f"{where}.log_ids", "must be a non-empty list of log ids")
        for i, log_id in enumerate(obj["log_ids"]):
            if log_id not in ids:
                _fail(f"{where}.log_ids[{i}]", f"no log with id {log_id!r} in the scene")
        count = obj.get("expected_count", len(obj["log_ids"]))
        choice = OperatorChoice(tuple(obj["log_ids"]), _string(obj["grasp"], f"{where}.grasp"),
                                _integer(count, f"{where}.expected_count", 1, len(logs)))
    return Scene(name, logs, _string(doc.get("description", ""), f"{source}.description"),
                 _string(doc.get("source", ""), f"{source}.source"), choice)


def load_scene_file(path: Path | str) -> Scene:
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise SceneError(f"{path}: not valid JSON: {exc}") from None
    except OSError as exc:
        raise SceneError(f"{path}: cannot read: {exc}") from None
    return scene_from_dict(doc, str(path))


def scene_to_dict(scene: Scene) -> dict:
    doc: dict[str, Any] = {"name": scene.name}
    if scene.description:
        doc["description"] = scene.description
    if scene.source:
        doc["source"] = scene.source
    logs = []
    for log in scene.logs:
        item = {"id": log.id, "length": round(log.length, 4), "diameter": round(log.diameter, 4),
                "position": [round(v, 5) for v in log.position],
                "rpy": [round(v, 6) for v in log.rpy]}
        if log.pile is not None:
            item["pile"] = log.pile
        logs.append(item)
    doc["logs"] = logs
    if scene.operator_choice is not None:
        c = scene.operator_choice
        doc["operator_choice"] = {"log_ids": list(c.log_ids), "grasp": c.grasp,
                                  "expected_count": c.expected_count}
    return doc


def scene_to_json(scene: Scene) -> str:
    """Pretty JSON with one log per line."""
    doc = scene_to_dict(scene)
    logs = doc.pop("logs")
    head = json.dumps(doc, indent=1)[:-2]
    body = ",\n".join("  " + json.dumps(log) for log in logs)
    return f'{head},\n "logs": [\n{body}\n ]\n}}'
