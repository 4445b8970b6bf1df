"""The CAN bridge's step object: what the Zenoh handlers leave for the control loop, one control
cycle (the pure `safety.step` between the master's CANopen I/O), the control loop's slot timing
and the node supervisor. The process shell (service.py) only wires keys and threads to it."""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Callable

import can

from crane.description import ALL_JOINTS, JOINT_LIMITS
from runtime import MalformedMessage
from schemas.grapple import CLOSE, HOLD, OPEN

from . import safety
from .master import CraneMaster
from .messages import fault, joint_state, setpoint_positions
from .settings import Settings


@dataclass
class Inbox:
    """What the Zenoh handlers leave for the control loop."""
    lock: threading.Lock = field(default_factory=threading.Lock)
    setpoint: safety.Setpoint | None = None
    bad_setpoint: str = ""
    grapple: int = HOLD
    estop: bool = False


@dataclass
class CycleStats:
    cycles: int = 0
    late: int = 0
    missed: int = 0
    max_lateness_s: float = 0.0
    max_cycle_s: float = 0.0   # the longest a cycle's own work took


class Bridge:
    """Setpoints in, CANopen out; encoders in, joint_states and faults out through `put(key, msg)`.
    `now` is the service clock (setpoint ages); the bus and its timeouts run on wall time."""

    def __init__(self, settings: Settings, crane, master: CraneMaster, now: Callable[[], float],
                 put: Callable[[str, object], None], log, stopping: threading.Event,
                 count_error: Callable[[], None] = lambda: None):
        self.settings = settings
        self.crane = crane
        self.master = master
        self.now = now
        self.put = put
        self.log = log
        self.safety = safety.SafetySettings(
            joints=crane.joints, limits={j: JOINT_LIMITS[j] for j in crane.joints},
            setpoint_timeout_s=settings.setpoint_timeout_s, max_jump=settings.max_setpoint_jump)
        self.inbox = Inbox()
        self.stats = CycleStats()
        self.state = safety.SafetyState()
        self.period = 1.0 / settings.control_rate_hz
        self.last_states = 0.0   # monotonic time joint_states last went out
        self.bus_error = ""      # why the last send failed ("" while sending works)
        self.stopping = stopping
        self.count_error = count_error
        # joint_states go out when every live encoder has sent a new TPDO (lowest latency); the
        # control cycle sends them itself only if no complete set came for 1.5 periods
        master.on_feedback_set = self.publish_states

    # --- the Zenoh handlers
    def on_setpoint(self, msg) -> None:
        try:
            positions = setpoint_positions(msg, self.crane.joints, ALL_JOINTS)
        except ValueError as exc:
            with self.inbox.lock:
                self.inbox.bad_setpoint = str(exc)
            raise MalformedMessage(f"setpoint refused: {exc}") from None
        with self.inbox.lock:
            self.inbox.setpoint = safety.Setpoint(positions, self.now())
            self.inbox.bad_setpoint = ""

    def on_grapple(self, msg) -> None:
        if msg.command not in (OPEN, CLOSE, HOLD):
            raise MalformedMessage(f"grapple command {msg.command} is not OPEN({OPEN}), CLOSE({CLOSE}) or HOLD({HOLD})")
        with self.inbox.lock:
            self.inbox.grapple = msg.command

    def on_estop(self, msg) -> None:
        with self.inbox.lock:
            self.inbox.estop = bool(msg.engaged)
        self.log.warning("e-stop " + ("engaged" if msg.engaged else "reset"), extra={"reason": msg.reason})

    # --- the control thread
    def publish_states(self, feedback) -> None:
        if self.stopping.is_set():  # the session closes before the CAN notifier stops
            return
        self.put("joint_states", joint_state(self.now(), {j: f.position for j, f in feedback.items()},
                                             {j: f.velocity for j, f in feedback.items()}))
        self.last_states = time.monotonic()

    def cycle(self, counter: int) -> None:
        s, master = self.settings, self.master
        feedback = master.feedback()
        mono = time.monotonic()
        lost = safety.lost_nodes(master.heartbeats(), {j: f.received for j, f in feedback.items()}, mono,
                                 master.started, s.heartbeat_timeout_s, s.feedback_timeout_s)
        live = tuple(j for j in self.crane.joints if j in feedback and j not in lost)
        master.expect(live)
        now = self.now()
        with self.inbox.lock:
            inbox = self.inbox
            inputs = safety.CycleInputs(now=now, measured={j: feedback[j].position for j in live}, lost=lost,
                                        setpoint=inbox.setpoint, grapple=inbox.grapple, estop=inbox.estop,
                                        bad_setpoint=inbox.bad_setpoint)
        previous = self.state.mode
        self.state, command, events = safety.step(self.state, inputs, self.safety)
        if command.positions is not None:
            try:
                master.send(command.positions, command.valves_enabled, command.grapple, counter)
            except can.CanError as exc:
                if not self.bus_error:
                    self.put("crane_faults", fault(now, "bus_error", f"sending to the PLC failed: {exc}", True))
                self.bus_error = str(exc) or type(exc).__name__
            else:
                if self.bus_error:
                    self.put("crane_faults", fault(now, "bus_error", f"cleared: {self.bus_error}", False))
                self.bus_error = ""
        if live and time.monotonic() - self.last_states > 1.5 * self.period:
            self.publish_states({j: feedback[j] for j in live})
        for event in events:
            self.put("crane_faults", fault(now, event.code, event.detail, event.active, event.subject))
            self.log.warning("fault", extra={"code": event.code, "detail": event.detail, "active": event.active})
        if command.mode != previous:
            self.log.info("mode", extra={"from": previous, "to": command.mode})

    def control_loop(self, on_start: Callable[[], None] = lambda: None) -> None:
        """Cycles on wall-time slots until stopped: a late slot is counted, whole slots passed are
        counted missed and skipped (no burst)."""
        on_start()
        period = self.period
        late_after = self.settings.late_fraction * period
        stats = self.stats
        slot = 0
        next_t = time.monotonic()
        while not self.stopping.is_set():
            slot += 1
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0 and self.stopping.wait(delay):
                break
            lateness = time.monotonic() - next_t
            if lateness >= period:
                skipped = int(lateness // period)
                stats.missed += skipped
                slot += skipped
                next_t += skipped * period
                self.log.warning("missed control cycles", extra={"missed": skipped, "lateness_ms": lateness * 1e3})
            elif lateness > late_after:
                stats.late += 1
            stats.max_lateness_s = max(stats.max_lateness_s, lateness)
            stats.cycles += 1
            began = time.monotonic()
            try:
                self.cycle(slot)
            except Exception:
                self.count_error()
                self.log.exception("control cycle failed")
            stats.max_cycle_s = max(stats.max_cycle_s, time.monotonic() - began)

    # --- the supervisor thread
    def supervise(self) -> None:
        """Sets up nodes that boot or appear (SDO + NMT start), off the control thread."""
        retry_at: dict[str, float] = {}
        reported: dict[str, str] = {}
        master = self.master
        while not self.stopping.wait(0.05):
            for name in master.pending_setup():
                if time.monotonic() < retry_at.get(name, 0.0):
                    continue
                try:
                    master.set_up(name)
                    self.log.info("node started", extra={"node": name})
                except Exception as exc:
                    retry_at[name] = time.monotonic() + 1.0
                    self.log.warning("node set-up failed", extra={"node": name, "error": str(exc)})
                    error = master.setup_errors.get(name)
                    if error and reported.get(name) != error:
                        reported[name] = error
                        self.put("crane_faults", fault(self.now(), "config_mismatch", error, True))
