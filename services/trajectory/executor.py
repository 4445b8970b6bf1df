"""Runs a planned motion on the control clock: one tick -> one setpoint (pure, no I/O).

Each step follows its path, then waits until the measured joints reach the path's end (or fails
after the tracking timeout), then waits its extra time. Phase changes and grapple commands come
out of `tick` for the service to publish.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .motions import JOINTS, Step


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
                 tolerance: float, tracking_timeout_s: float):
        if not steps:
            raise ValueError("a motion needs at least one step")
        self.steps = steps
        self.tolerance = tolerance
        self.tracking_timeout_s = tracking_timeout_s
        self.hold = np.asarray(hold, float).copy()
        self.index = -1
        self.phase = ""
        self.finished = False
        self._enter_time = start_time
        self._reached_at: float | None = None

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

    def tick(self, now: float, measured: np.ndarray | None) -> Tick:
        """The setpoint for time `now`, advancing through the steps."""
        tick = Tick(self.hold.copy(), np.zeros_like(self.hold))
        if self.finished:
            tick.done = True
            return tick
        if self.index < 0:
            self._enter(0, now, tick)
        while True:
            step = self.steps[self.index]
            elapsed = now - self._enter_time
            if step.path is not None and elapsed < step.path.duration:
                pos, vel, _ = step.path.sample(elapsed)
                tick.position, tick.velocity = pos, vel
                return tick
            if step.path is not None:
                self.hold = step.path.end
                tick.position = self.hold.copy()
                tick.velocity = np.zeros_like(self.hold)
                if self._reached_at is None:
                    error = np.inf if measured is None else float(np.max(np.abs(measured - self.hold)))
                    if step.track and error > self.tolerance:
                        if elapsed - step.path.duration > self.tracking_timeout_s:
                            self.finished = True
                            worst = "" if measured is None else JOINTS[int(np.argmax(np.abs(measured - self.hold)))]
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
    def total_duration(self) -> float:
        """Nominal duration (paths plus waits, no tracking delay), s."""
        return sum((s.path.duration if s.path else 0.0) + s.wait_s for s in self.steps)
