"""The loading cycle as an explicit state machine (pure: messages and times in, actions out).

    home -> perceive -> cluster -> render -> grasp -> execute -> verify -> unload -> tally
      ^                                                                                |
      +--------------------------- next cycle (perceive) <------------------------------+

Every step has a timeout; a step that times out, or whose service comes back after a restart,
is retried (its request sent again) up to `max_retries` times, then the cycle is aborted and the
crane goes home for a fresh cycle. Loading ends when the area is clear (consecutive empty
perceptions) or after `max_failed_cycles` aborted or empty-handed cycles in a row. In "pick" mode
one cycle ends after the lift, holding the load (the thesis' evaluation protocol).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from schemas import codec

from .settings import Settings

WAITING_STATES = ("home", "perceive", "cluster", "render", "grasp", "execute", "verify", "unload")
IDLE_STATES = ("idle", "done", "stopped")


@dataclass
class Event:
    """One loader_msgs/CycleEvent."""
    cycle: int
    from_state: str
    to_state: str
    kind: str          # transition | abort | retry | timeout | done
    reason: str
    attempt: int


@dataclass
class RenderCommand:
    request_id: int
    cluster: Any       # loader_msgs/LogCluster


@dataclass
class MotionCommand:
    request_id: int
    action: str        # grasp | unload | home | stop
    grasp: Any = None  # loader_msgs/Grasp for action grasp


@dataclass
class CycleCommandOut:
    command: str       # start | stop
    cycle: int


@dataclass
class Inventory:
    cycles: int = 0
    grasps_attempted: int = 0
    grasps_succeeded: int = 0
    logs_loaded: int = 0
    cycle_times: list[float] = field(default_factory=list)


def stamp_of(msg) -> float:
    return codec.seconds(msg.header.stamp)


class CycleMachine:
    def __init__(self, settings: Settings, inventory: Inventory | None = None, first_request_id: int = 1):
        self.settings = settings
        self.inventory = inventory or Inventory()
        self.state = "idle"
        self.cycle = self.inventory.cycles
        self.attempt = 0
        self.entered = 0.0
        self.cycle_start = 0.0
        self.failed_cycles = 0
        self.empty_perceptions = 0
        self.request_id = first_request_id - 1
        self.paused_state = ""
        self.logs = None            # LogArray that started the cycle
        self.target = None          # LogCluster being loaded
        self.grasp = None           # Grasp being executed
        self.held = 0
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
        elif s == "render" or (s == "grasp" and self.attempt > 0):
            # a grasp retry renders again: the grasp service answers each render afresh
            self._out.append(RenderCommand(self._next_id(), self.target))
        elif s == "execute":
            if self.attempt == 0:
                self.inventory.grasps_attempted += 1
                self._out.append(self.inventory)
            self._out.append(MotionCommand(self._next_id(), "grasp", self.grasp))
        elif s == "unload":
            self._out.append(MotionCommand(self._next_id(), "unload"))
        elif s == "verify" and self.settings.verify_source == "none":
            self.held = 1
            self._go("unload", now, "verification off: one log assumed")

    def _new_cycle(self, now: float, reason: str) -> None:
        self.cycle += 1
        self.cycle_start = now
        self.logs = self.target = self.grasp = None
        self.held = 0
        self._out.append(CycleCommandOut("start", self.cycle))
        self._go("perceive", now, reason)

    def _retry(self, now: float, reason: str) -> None:
        if self.attempt >= self.settings.max_retries:
            self._abort(now, f"{self.state}: {reason} (after {self.attempt} retries)")
            return
        self.attempt += 1
        self._emit("retry", self.state, reason)
        self.entered = now
        self._enter(now)

    def _abort(self, now: float, reason: str) -> None:
        """End this cycle unsuccessfully: home for a new one, or finish (pick mode, giving up)."""
        self.failed_cycles += 1
        if self.failed_cycles >= self.settings.max_failed_cycles:
            self._emit("abort", "done", reason)
            self._finish(now, f"giving up after {self.failed_cycles} failed cycles: {reason}")
        elif self.settings.mode == "pick":
            self._emit("abort", "done", reason)
            self._finish(now, f"pick failed: {reason}")
        else:
            self._emit("abort", "home", reason)
            self.state, self.entered, self.attempt = "home", now, 0
            self._enter(now)

    def _finish(self, now: float, reason: str, to: str = "done") -> None:
        self._emit("done", to, reason)
        self.finish_reason = reason
        self.state, self.entered, self.attempt = to, now, 0
        self._out.append(CycleCommandOut("stop", self.cycle))

    # --- operator ------------------------------------------------------------------------------
    def start(self, now: float) -> list:
        if self.state in IDLE_STATES:
            self.failed_cycles = 0
            self.empty_perceptions = 0
            self.finish_reason = ""
            self._go("home", now, "start")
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
    def on_logs(self, msg, now: float) -> list:
        fresh = stamp_of(msg) >= self.entered + self.settings.perceive_settle_s
        if self.state == "perceive" and fresh:
            if msg.logs:
                self.empty_perceptions = 0
                self.logs = msg
                self._go("cluster", now, f"{len(msg.logs)} logs seen")
            else:
                self.empty_perceptions += 1
                if self.empty_perceptions >= self.settings.clear_confirmations:
                    self._finish(now, f"area clear: no logs in {self.empty_perceptions} perceptions")
        elif self.state == "verify" and fresh and self.settings.verify_source == "perception":
            remaining = self._logs_left_in_pile(msg)
            self._verified(now, len(self.target.logs) - remaining, "perception")
        return self._flush()

    def on_clusters(self, msg, now: float) -> list:
        if self.state == "cluster" and stamp_of(msg) >= stamp_of(self.logs) - 1e-6:
            if msg.target_index < 0 or msg.target_index >= len(msg.clusters):
                self._go("perceive", now, "no pile among the logs")
            else:
                self.target = msg.clusters[msg.target_index]
                self._go("render", now, f"pile {self.target.id} of {len(self.target.logs)} logs, "
                                        f"{self.target.distance_to_base:.2f} m out")
        return self._flush()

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
                self.grasp = msg
                self._go("execute", now, f"grasp at ({p.x:.2f}, {p.y:.2f}, {p.z:.2f}) yaw "
                                         f"{msg.yaw:.2f} quality {msg.quality:.2f}")
        return self._flush()

    def on_motion_status(self, msg, now: float) -> list:
        if self.state not in ("home", "execute", "unload") or msg.request_id != self.request_id:
            return self._flush()
        if msg.state == "refused":
            if self.state == "home":
                self._finish(now, f"crane cannot go home: {msg.reason}")
            else:
                self._abort(now, f"{self.state} refused: {msg.reason}")
        elif msg.state == "failed":
            self._retry(now, f"motion failed in {msg.phase}: {msg.reason}")
        elif msg.state == "done":
            if self.state == "home":
                self._new_cycle(now, "crane home")
            elif self.state == "execute":
                if self.settings.mode == "pick":
                    self._finish(now, "picked: grasp executed and load lifted")
                else:
                    self._go("verify", now, "grasp executed and lifted")
            else:
                self._go("tally", now, "unloaded into the bunk")
                self._tally(now)
        return self._flush()

    def on_grapple_state(self, msg, now: float) -> list:
        if (self.state == "verify" and self.settings.verify_source == "grapple_state"
                and stamp_of(msg) >= self.entered + self.settings.perceive_settle_s
                and msg.count_confidence >= self.settings.min_count_confidence):
            self._verified(now, int(msg.log_count), "grapple_state")
        return self._flush()

    def on_service_back(self, service: str, now: float) -> list:
        """A service this step depends on came back (restarted): retry the step at once."""
        if self.state in WAITING_STATES and service in self.depends_on():
            self._retry(now, f"{service} restarted")
        return self._flush()

    def tick(self, now: float) -> list:
        if self.state in WAITING_STATES:
            limit = self.settings.timeouts_s[self.state]
            if now - self.entered > limit:
                self._emit("timeout", self.state, f"no answer within {limit:.0f} s")
                self._retry(now, f"timeout after {limit:.0f} s")
        return self._flush()

    # --- helpers -------------------------------------------------------------------------------
    def depends_on(self) -> tuple[str, ...]:
        """The services the current step waits on (a motion: the trajectory service and the CAN
        bridge, without whose joint_states it stalls)."""
        verify = {"grapple_state": ("counting",), "perception": ("perception",), "none": ()}
        motion = ("trajectory", "can_bridge")
        return {"home": motion, "perceive": ("perception",), "cluster": ("clustering",),
                "render": ("rendering",), "grasp": ("grasp",), "execute": motion,
                "verify": verify[self.settings.verify_source], "unload": motion
                }.get(self.state, ())

    def _logs_left_in_pile(self, log_array) -> int:
        c = self.target.centre
        s = self.settings
        return sum(1 for log in log_array.logs
                   if log.pose.position.z <= s.ground_log_max_height_m
                   and math.hypot(log.pose.position.x - c.x, log.pose.position.y - c.y) <= s.pile_radius_m)

    def _verified(self, now: float, held: int, source: str) -> None:
        if held > 0:
            self.held = held
            self._go("unload", now, f"{held} log(s) held ({source})")
        else:
            self._abort(now, f"grasp missed: no log held ({source})")

    def _tally(self, now: float) -> None:
        inv = self.inventory
        inv.cycles += 1
        inv.grasps_succeeded += 1
        inv.logs_loaded += self.held
        inv.cycle_times.append(now - self.cycle_start)
        self.failed_cycles = 0
        self._out.append(inv)
        self._new_cycle(now, f"{self.held} log(s) loaded, {inv.logs_loaded} in the bunk")
