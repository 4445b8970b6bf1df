"""The crane's CANopen network map (network.toml + EDS files): nodes, PDOs and scaling.

Both sides of the bus read this: the CAN bridge (NMT master) and the simulated devices. Loading
checks the map against the EDS files, so the two can never disagree silently.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Literal

import canopen

from schemas.canopen import MAP_DIR
from schemas.grapple import CLOSE as GRAPPLE_CLOSE, HOLD as GRAPPLE_HOLD, OPEN as GRAPPLE_OPEN

DEFAULT_MAP = MAP_DIR / "network.toml"

INT16_MIN, INT16_MAX = -32768, 32767
CONTROL_VALVES_ENABLED = 0x01

# Object indices both sides address (see the EDS files for their definitions).
POSITION, SPEED, STEPS_PER_REV, LINEAR_STEP, CYCLIC_TIMER, HEARTBEAT_TIME = (
    0x6004, 0x6030, 0x6001, 0x6005, 0x6200, 0x1017)
SETPOINT, GRAPPLE, CONTROL, CYCLE_COUNTER = 0x2000, 0x2001, 0x2002, 0x2003
RECEIVED_SETS, MISSED_CYCLES, DEADLINE_HOLDS = 0x2100, 0x2101, 0x2102
ENCODER_TPDO_MAP = ((POSITION, 0, 32), (SPEED, 1, 16))


class NetworkMapError(ValueError):
    """network.toml (or an EDS it names) is wrong; the message names the field."""


class SetpointRangeError(ValueError):
    """A setpoint that the PLC's INTEGER16 object cannot carry."""


@dataclass(frozen=True)
class EncoderChannel:
    """One joint's encoder node and its setpoint slot at the PLC."""

    joint: str
    node_id: int
    eds: Path
    kind: Literal["rotary", "linear"]
    tpdo_cob_id: int
    setpoint_subindex: int
    setpoint_unit: float
    steps_per_rev: int = 0
    zero_count: int = 0
    position_step_m: float = 0.0
    speed_step_m_s: float = 0.0

    # --- 6004h / 6030h.1 (encoder side encodes, bridge decodes)
    def position_from_counts(self, counts: int) -> float:
        if self.kind == "linear":
            return counts * self.position_step_m
        turn = ((counts - self.zero_count) % self.steps_per_rev) / self.steps_per_rev
        angle = turn * 2.0 * math.pi
        return angle - 2.0 * math.pi if angle >= math.pi else angle  # single-turn: [-pi, pi)

    def counts_from_position(self, value: float) -> int:
        if self.kind == "linear":
            return round(value / self.position_step_m)
        return (round(value * self.steps_per_rev / (2.0 * math.pi)) + self.zero_count) % self.steps_per_rev

    def velocity_from_raw(self, raw: int) -> float:
        if self.kind == "linear":
            return raw * self.speed_step_m_s
        return raw * 2.0 * math.pi / self.steps_per_rev

    def raw_from_velocity(self, velocity: float) -> int:
        unit = self.speed_step_m_s if self.kind == "linear" else 2.0 * math.pi / self.steps_per_rev
        return max(INT16_MIN, min(INT16_MAX, round(velocity / unit)))  # the sensor saturates

    # --- 2000h.n (bridge encodes, PLC decodes)
    def setpoint_raw(self, value: float) -> int:
        raw = round(value / self.setpoint_unit)
        if not INT16_MIN <= raw <= INT16_MAX:
            raise SetpointRangeError(f"{self.joint} setpoint {value} does not fit 2000h.{self.setpoint_subindex}")
        return raw

    def setpoint_value(self, raw: int) -> float:
        return raw * self.setpoint_unit


@dataclass(frozen=True)
class PlcNode:
    node_id: int
    eds: Path
    setpoints_cob_id: int
    commit_cob_id: int


@dataclass(frozen=True)
class CraneNetwork:
    plc: PlcNode
    encoders: tuple[EncoderChannel, ...]

    @property
    def joints(self) -> tuple[str, ...]:
        return tuple(e.joint for e in self.encoders)

    def encoder(self, joint: str) -> EncoderChannel:
        for e in self.encoders:
            if e.joint == joint:
                return e
        raise KeyError(f"no encoder for joint {joint!r} (joints: {', '.join(self.joints)})")


def _field(table: dict, name: str, kind: type, where: str):
    if name not in table:
        raise NetworkMapError(f"{where}: missing field {name!r}")
    value = table[name]
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, kind) or isinstance(value, bool):
        raise NetworkMapError(f"{where}: field {name!r} must be {kind.__name__}, got {value!r}")
    return value


def _eds(directory: Path, table: dict, where: str) -> Path:
    path = directory / _field(table, "eds", str, where)
    if not path.is_file():
        raise NetworkMapError(f"{where}: field 'eds': no file {path}")
    return path


def _od_default(od, index: int, sub: int | None = None):
    entry = od[index] if sub is None else od[index][sub]
    return entry.default


def _mapped(od, map_index: int) -> list[tuple[int, int, int]]:
    count = _od_default(od, map_index, 0)
    entries = [_od_default(od, map_index, i) for i in range(1, count + 1)]
    return [(v >> 16, (v >> 8) & 0xFF, v & 0xFF) for v in entries]


def _check_encoder(ch: EncoderChannel, where: str) -> None:
    od = canopen.import_od(str(ch.eds), ch.node_id)
    if _od_default(od, 0x1800, 1) != ch.tpdo_cob_id:
        raise NetworkMapError(
            f"{where}: field 'tpdo_cob_id' 0x{ch.tpdo_cob_id:X} differs from the EDS 1800h.1 "
            f"(0x{_od_default(od, 0x1800, 1):X})")
    if tuple(_mapped(od, 0x1A00)) != ENCODER_TPDO_MAP:
        raise NetworkMapError(f"{where}: EDS {ch.eds.name} TPDO1 does not map 6004h, 6030h.1")
    if ch.kind == "rotary" and _od_default(od, STEPS_PER_REV) != ch.steps_per_rev:
        raise NetworkMapError(f"{where}: field 'steps_per_rev' differs from the EDS 6001h")
    if ch.kind == "linear" and _od_default(od, LINEAR_STEP, 1) != round(ch.position_step_m * 1e9):
        raise NetworkMapError(f"{where}: field 'position_step_m' differs from the EDS 6005h.1 (nm)")
    if ch.kind == "linear" and _od_default(od, LINEAR_STEP, 2) != round(ch.speed_step_m_s * 1e9):
        raise NetworkMapError(f"{where}: field 'speed_step_m_s' differs from the EDS 6005h.2 (nm/s)")


def _check_plc(plc: PlcNode, encoders: tuple[EncoderChannel, ...], where: str) -> None:
    od = canopen.import_od(str(plc.eds), plc.node_id)
    for field, comm in (("setpoints_cob_id", 0x1400), ("commit_cob_id", 0x1401)):
        if _od_default(od, comm, 1) != getattr(plc, field):
            raise NetworkMapError(f"{where}: field {field!r} differs from the EDS {comm:X}h.1")
    mapped = _mapped(od, 0x1600) + _mapped(od, 0x1601)
    slots = {sub for index, sub, _ in mapped if index == SETPOINT}
    for ch in encoders:
        if ch.setpoint_subindex not in slots:
            raise NetworkMapError(
                f"{where}: {ch.joint} field 'setpoint_subindex' {ch.setpoint_subindex} is not mapped to an RPDO")
    for needed in (GRAPPLE, CONTROL, CYCLE_COUNTER):
        if (needed, 0) not in {(i, s) for i, s, _ in _mapped(od, 0x1601)}:
            raise NetworkMapError(f"{where}: EDS {plc.eds.name} RPDO2 must map {needed:X}h")


def parse_network(doc: dict, directory: Path = MAP_DIR, source: str = "network.toml") -> CraneNetwork:
    plc_table = doc.get("plc")
    if not isinstance(plc_table, dict):
        raise NetworkMapError(f"{source}: missing table [plc]")
    where = f"{source} [plc]"
    plc = PlcNode(
        node_id=_field(plc_table, "node_id", int, where),
        eds=_eds(directory, plc_table, where),
        setpoints_cob_id=_field(plc_table, "setpoints_cob_id", int, where),
        commit_cob_id=_field(plc_table, "commit_cob_id", int, where),
    )
    rows = doc.get("encoder")
    if not isinstance(rows, list) or not rows:
        raise NetworkMapError(f"{source}: missing [[encoder]] entries")
    encoders = []
    for i, row in enumerate(rows):
        where = f"{source} [[encoder]] #{i + 1}"
        kind = _field(row, "kind", str, where)
        if kind not in ("rotary", "linear"):
            raise NetworkMapError(f"{where}: field 'kind' must be 'rotary' or 'linear', got {kind!r}")
        common = dict(
            joint=_field(row, "joint", str, where),
            node_id=_field(row, "node_id", int, where),
            eds=_eds(directory, row, where),
            kind=kind,
            tpdo_cob_id=_field(row, "tpdo_cob_id", int, where),
            setpoint_subindex=_field(row, "setpoint_subindex", int, where),
            setpoint_unit=_field(row, "setpoint_unit", float, where),
        )
        if kind == "rotary":
            ch = EncoderChannel(**common, steps_per_rev=_field(row, "steps_per_rev", int, where),
                                zero_count=_field(row, "zero_count", int, where))
        else:
            ch = EncoderChannel(**common, position_step_m=_field(row, "position_step_m", float, where),
                                speed_step_m_s=_field(row, "speed_step_m_s", float, where))
        if not 1 <= ch.node_id <= 127:
            raise NetworkMapError(f"{where}: field 'node_id' {ch.node_id} is not a CANopen node id (1-127)")
        _check_encoder(ch, where)
        encoders.append(ch)
    for name in ("joint", "node_id", "setpoint_subindex"):
        values = [getattr(e, name) for e in encoders] + ([plc.node_id] if name == "node_id" else [])
        if len(set(values)) != len(values):
            raise NetworkMapError(f"{source}: field {name!r} repeats across nodes: {values}")
    _check_plc(plc, tuple(encoders), f"{source} [plc]")
    return CraneNetwork(plc=plc, encoders=tuple(encoders))


@lru_cache(maxsize=4)
def load_network(path: str | Path = DEFAULT_MAP) -> CraneNetwork:
    """The network map at `path` (default: schemas/canopen/network.toml), checked against its EDS files."""
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise NetworkMapError(f"{path}: network map not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise NetworkMapError(f"{path}: not valid TOML: {exc}") from None
    return parse_network(doc, path.parent, str(path))
