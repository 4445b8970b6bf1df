"""Runs a planned motion on the control clock: one tick -> one setpoint (pure, no I/O).

Each step follows its path, then waits until the measured joints reach the path's end (or fails
after the tracking timeout), then waits its extra time; the joints a step lets the load turn
(Step.yielding: the rotator while the tongs close on and lift a load) are not waited for. Phase changes and grapple commands come
out of `tick` for the service to publish.

The motion runs on its own clock, which never runs ahead of the crane: it advances with the
service clock but at most `max_advance_s` per tick (a starved process resumes where it left off
instead of jumping the setpoint ahead), not at all while the CAN bridge holds the crane, and
slower as the crane lags the setpoint (lag_slow..lag_stop). A setpoint that jumps ahead of a held
crane is what shakes a log out of a friction grasp when the crane starts again. Stalled longer
than the tracking timeout, the motion fails.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .motions import JOINTS, Step

# The motion counts as stalled while its clock runs at most this fraction of the service clock.
STALLED_SCALE = 0.05


@dataclass
class Tick:
    position: np.ndarray
    velocity: np.ndarray
    phases: list[str] = field(default_factory=list)   # phases entered during this tick
    grapple: list[int] = field(default_factory=list)  # grapple commands to send now
    done: bool = False
    failure: str = ""


class Executor:
    def __init__(self, steps: list[Step], start_time: float, hold: np.ndarray,
                 tolerance: float, tracking_timeout_s: float, max_advance_s: float = 0.06,
                 lag_slow: float = 0.08, lag_stop: float = 0.2):
        if not steps:
            raise ValueError("a motion needs at least one step")
        if not 0 < lag_slow < lag_stop:
            raise ValueError(f"need 0 < lag_slow < lag_stop, got {lag_slow}, {lag_stop}")
        self.steps = steps
        # per step, 1 for each joint it tracks, 0 for the ones it lets the load turn (Step.yielding)
        self._tracked = [np.array([0.0 if j in step.yielding else 1.0 for j in JOINTS]) for step in steps]
        self.tolerance = tolerance
        self.tracking_timeout_s = tracking_timeout_s
        self.max_advance_s = max_advance_s
        self.lag_slow, self.lag_stop = lag_slow, lag_stop
        self.hold = np.asarray(hold, float).copy()
        self.index = -1
        self.phase = ""
        self.finished = False
        self._clock = 0.0                 # the motion's own clock (see the module docstring)
        self._last_now = start_time
        self._setpoint = self.hold.copy()
        self._stalled_s = 0.0
        self._scale = 1.0                 # motion clock rate of the latest tick
        self._enter_time = 0.0
        self._reached_at: float | None = None

    def _advance(self, now: float, measured: np.ndarray | None, holding: str) -> str:
        """Advance the motion clock for this tick; the reason it stalls ("" while it runs)."""
        elapsed = max(now - self._last_now, 0.0)
        self._last_now = now
        step = self.steps[self.index] if self.index >= 0 else None
        moving = step is not None and step.path is not None and self._clock - self._enter_time < step.path.duration
        scale, why = 1.0, ""
        if holding:
            scale, why = 0.0, f"the CAN bridge holds the crane ({holding})"
        elif moving and measured is not None:
            lag = np.abs(measured - self._setpoint) * self._tracked[self.index]
            worst = int(np.argmax(lag))
            scale = float(np.clip((self.lag_stop - lag[worst]) / (self.lag_stop - self.lag_slow), 0.0, 1.0))
            if scale <= STALLED_SCALE:   # the clock creeps towards lag_stop, never quite stops
                why = f"the crane lags the setpoint by {lag[worst]:.3f} ({JOINTS[worst]})"
        self._stalled_s = self._stalled_s + elapsed if why else 0.0
        self._clock += scale * min(elapsed, self.max_advance_s)
        self._scale = scale
        return why

    def _enter(self, i: int, now: float, tick: Tick) -> None:
        self.index = i
        self._enter_time = now
        self._reached_at = None
        step = self.steps[i]
        if step.phase != self.phase:
            self.phase = step.phase
            tick.phases.append(step.phase)
        if step.grapple is not None:
            tick.grapple.append(step.grapple)

    def tick(self, now: float, measured: np.ndarray | None, holding: str = "") -> Tick:
        """The setpoint for service time `now`, advancing through the steps. `holding`: why the
        CAN bridge holds the crane now ("" when it follows)."""
        tick = self._tick(now, measured, holding)
        self._setpoint = tick.position
        return tick

    def _tick(self, now: float, measured: np.ndarray | None, holding: str) -> Tick:
        tick = Tick(self.hold.copy(), np.zeros_like(self.hold))
        if self.finished:
            tick.done = True
            return tick
        stalled = self._advance(now, measured, holding)
        if stalled and self._stalled_s > self.tracking_timeout_s:
            self.finished = True
            tick.position = self._setpoint.copy()
            tick.failure = f"{self.phase or self.steps[0].phase}: stalled {self._stalled_s:.1f} s: {stalled}"
            return tick
        now = self._clock
        if self.index < 0:
            self._enter(0, now, tick)
        while True:
            step = self.steps[self.index]
            elapsed = now - self._enter_time
            if step.path is not None and elapsed < step.path.duration:
                pos, vel, _ = step.path.sample(elapsed)
                tick.position, tick.velocity = pos, self._scale * vel
                return tick
            if step.path is not None:
                self.hold = step.path.end
                tick.position = self.hold.copy()
                tick.velocity = np.zeros_like(self.hold)
                if self._reached_at is None:
                    errors = None if measured is None else np.abs(measured - self.hold) * self._tracked[self.index]
                    error = np.inf if errors is None else float(np.max(errors))
                    if step.track and error > self.tolerance:
                        if elapsed - step.path.duration > self.tracking_timeout_s:
                            self.finished = True
                            worst = "" if errors is None else JOINTS[int(np.argmax(errors))]
                            tick.failure = (f"{step.phase}: joints did not reach the setpoint within "
                                            f"{self.tracking_timeout_s:.1f} s (error {error:.3f} {worst})")
                            return tick
                        return tick
                    self._reached_at = now
                waited = now - self._reached_at
            else:
                waited = elapsed
            if waited < step.wait_s:
                return tick
            if self.index + 1 >= len(self.steps):
                self.finished = True
                tick.done = True
                return tick
            self._enter(self.index + 1, now, tick)

    @property
    def setpoint(self) -> np.ndarray:
        """The position of the latest tick: where the setpoint stream is now."""
        return np.asarray(self._setpoint, float).copy()

    @property
    def total_duration(self) -> float:
        """Nominal duration (paths plus waits, no tracking delay), s."""
        return sum((s.path.duration if s.path else 0.0) + s.wait_s for s in self.steps)
