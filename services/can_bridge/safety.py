"""The safety layer between the setpoint streams and the PLC, as pure functions.

Every control cycle `step` takes what the bridge knows (latest setpoint and when it came, measured
positions, lost nodes, the e-stop latch) and decides what the PLC is told: follow the (clamped)
setpoint, hold latched positions, or lock the valves. Faults are reported on transitions only.

Rules:
- e-stop engaged: hold the positions measured when it engaged, valves locked, tongs HOLD, until an
  explicit reset; after the reset only a setpoint received after it moves the crane again.
- a lost node (heartbeat or feedback): same as e-stop while it lasts (fault heartbeat_lost).
- setpoint older than setpoint_timeout_s (or none yet): hold the positions measured when the hold
  began, valves enabled so the PLC holds actively; tongs keep their last command (a held log stays
  held). Fault stale_setpoint once a stream had started.
- setpoint outside the joint ranges (Table 4.2): clamped to the range and reported
  (setpoint_clamped, re-reported when the set of clamped joints changes).
- setpoint further than max_jump (rad or m) from the position commanded before it: refused, hold
  (setpoint_jump). Catches a stream resuming somewhere else after a hold.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal, Mapping

from schemas.grapple import HOLD as GRAPPLE_HOLD

Mode = Literal["waiting", "follow", "hold", "estop", "fault"]


@dataclass(frozen=True)
class SafetySettings:
    joints: tuple[str, ...]
    limits: Mapping[str, tuple[float, float]]
    setpoint_timeout_s: float = 0.2
    max_jump: float = 0.3


@dataclass(frozen=True)
class Setpoint:
    positions: Mapping[str, float]
    received_at: float  # service clock


@dataclass(frozen=True)
class CycleInputs:
    now: float                          # service clock
    measured: Mapping[str, float]       # latest positions of the encoders that are alive
    lost: frozenset[str] = frozenset()  # nodes (joint names, "plc") whose heartbeat/feedback is lost
    setpoint: Setpoint | None = None
    grapple: int = GRAPPLE_HOLD         # latest grapple command
    estop: bool = False                 # the e-stop latch
    bad_setpoint: str = ""              # why the latest setpoint message was refused ("" if it was not)


@dataclass(frozen=True)
class Command:
    positions: Mapping[str, float] | None  # None: nothing to command yet (send nothing)
    valves_enabled: bool
    grapple: int
    mode: Mode


@dataclass(frozen=True)
class FaultEvent:
    code: str
    detail: str
    active: bool
    subject: str = ""   # the node of a heartbeat_lost


@dataclass(frozen=True)
class SafetyState:
    mode: Mode = "waiting"
    hold: Mapping[str, float] | None = None   # positions latched when the current hold began
    hold_since: float = -math.inf              # setpoints received before this do not count
    last_command: Mapping[str, float] | None = None
    active: Mapping[str, str] = field(default_factory=dict)  # fault key -> what identifies it


def clamp_setpoint(positions: Mapping[str, float], limits: Mapping[str, tuple[float, float]]
                   ) -> tuple[dict[str, float], list[tuple[str, float, float]]]:
    """Positions clamped into their ranges, and (joint, requested, clamped) for each one that moved."""
    clamped, changed = {}, []
    for joint, value in positions.items():
        lo, hi = limits[joint]
        c = min(max(value, lo), hi)
        clamped[joint] = c
        if c != value:
            changed.append((joint, value, c))
    return clamped, changed


def setpoint_is_stale(setpoint: Setpoint | None, now: float, timeout_s: float, not_before: float) -> bool:
    """No setpoint, one older than timeout_s, or one that came before the current hold began.

    A setpoint from more than timeout_s in the future is stale too: the sim clock went back (a plant
    reset), and without this the watchdog would wait for the clock to catch up.
    """
    if setpoint is None or setpoint.received_at <= not_before:
        return True
    return abs(now - setpoint.received_at) > timeout_s


def lost_nodes(last_heartbeat: Mapping[str, float | None], last_feedback: Mapping[str, float | None],
               now: float, started: float, heartbeat_timeout_s: float, feedback_timeout_s: float
               ) -> frozenset[str]:
    """Nodes whose heartbeat is older than the timeout (never seen: counted from `started`), and
    encoders that heartbeat but whose feedback PDO stopped. Times are one monotonic clock."""
    lost = set()
    for node, seen in last_heartbeat.items():
        if now - (started if seen is None else seen) > heartbeat_timeout_s:
            lost.add(node)
    for node, seen in last_feedback.items():
        if seen is not None and now - seen > feedback_timeout_s:
            lost.add(node)
    return frozenset(lost)


def _max_jump(a: Mapping[str, float], b: Mapping[str, float]) -> tuple[str, float]:
    joint = max(a, key=lambda j: abs(a[j] - b[j]))
    return joint, abs(a[joint] - b[joint])


def _fault_transitions(before: Mapping[str, str], now: dict[str, tuple[str, str]]) -> list[FaultEvent]:
    """now: key -> (identity, detail). Events for raised, changed and cleared faults."""
    events = []
    for key, (identity, detail) in now.items():
        if before.get(key) != identity:
            code, _, subject = key.partition(":")
            events.append(FaultEvent(code, detail, True, subject))
    for key in before:
        if key not in now:
            code, _, subject = key.partition(":")
            events.append(FaultEvent(code, f"cleared: {before[key]}", False, subject))
    return events


def step(state: SafetyState, inputs: CycleInputs, settings: SafetySettings
         ) -> tuple[SafetyState, Command, list[FaultEvent]]:
    """One control cycle: the next state, the command for the PLC, and fault transitions."""
    faults: dict[str, tuple[str, str]] = {}
    for node in sorted(inputs.lost):
        faults[f"heartbeat_lost:{node}"] = (node, f"{node}: heartbeat or feedback lost")
    if inputs.estop:
        faults["estop"] = ("engaged", "e-stop engaged")
    if inputs.bad_setpoint:
        faults["bad_setpoint"] = ("refused", f"setpoint refused: {inputs.bad_setpoint}")
    if inputs.setpoint is not None and setpoint_is_stale(inputs.setpoint, inputs.now, settings.setpoint_timeout_s,
                                                         -math.inf):
        age = inputs.now - inputs.setpoint.received_at
        when = f"{age:.3f} s old" if age >= 0 else f"{-age:.3f} s in the future (the clock went back)"
        faults["stale_setpoint"] = ("stale", f"last setpoint {when} (limit {settings.setpoint_timeout_s} s): holding")

    known = all(j in inputs.measured for j in settings.joints)
    reference = state.last_command or (dict(inputs.measured) if known else None)

    def hold_positions() -> dict[str, float] | None:
        if state.hold is not None and state.mode in ("hold", "estop", "fault"):
            return dict(state.hold)
        if known:
            return {j: inputs.measured[j] for j in settings.joints}
        if state.last_command is not None:  # a lost encoder: keep what it was told for that joint
            return {j: inputs.measured.get(j, state.last_command[j]) for j in settings.joints}
        return None

    if inputs.estop or inputs.lost:
        mode: Mode = "estop" if inputs.estop else "fault"
        positions = hold_positions()
        command = Command(positions, False, GRAPPLE_HOLD, mode)
        new = replace(state, mode=mode, hold=positions, hold_since=inputs.now)
    elif not known:
        command = Command(None, False, GRAPPLE_HOLD, "waiting")
        new = replace(state, mode="waiting", hold=None)
    elif setpoint_is_stale(inputs.setpoint, inputs.now, settings.setpoint_timeout_s, state.hold_since):
        positions = hold_positions()
        command = Command(positions, True, inputs.grapple, "hold")
        new = replace(state, mode="hold", hold=positions,
                      hold_since=state.hold_since if state.mode == "hold" else inputs.now)
    else:
        clamped, changed = clamp_setpoint(
            {j: inputs.setpoint.positions[j] for j in settings.joints}, settings.limits)
        if changed:
            detail = ", ".join(f"{j} {req:.4f} -> {c:.4f}" for j, req, c in changed)
            faults["setpoint_clamped"] = (",".join(j for j, _, _ in changed), f"clamped to Table 4.2: {detail}")
        joint, jump = _max_jump(clamped, reference)
        if jump > settings.max_jump:
            faults["setpoint_jump"] = ("jump", f"{joint} setpoint {jump:.3f} from the commanded position "
                                               f"(limit {settings.max_jump}): holding")
            positions = hold_positions()
            command = Command(positions, True, inputs.grapple, "hold")
            new = replace(state, mode="hold", hold=positions, hold_since=inputs.now)
        else:
            command = Command(clamped, True, inputs.grapple, "follow")
            new = replace(state, mode="follow", hold=None)

    if command.positions is not None:
        new = replace(new, last_command=dict(command.positions))
    events = _fault_transitions(state.active, faults)
    new = replace(new, active={k: v[0] for k, v in faults.items()})
    return new, command, events
