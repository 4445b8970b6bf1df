"""The simulated PLC's setpoint smoothing.

Setpoints come in steps, at uneven intervals in simulated time (the CAN bridge's wall-clock cycle
forwarding the trajectory's stream). A hydraulic crane's valves do not step: the spool and the
oil column follow a new setpoint with a lag. Fed the raw steps, the plant's PD motors jerk at the
setpoint rate, and that shaking works a log held by friction out of the tongs. So the setpoints
pass through a critically damped second-order lag (two first-order stages, time constant tau
each) before the motors, with its rate as the velocity feed-forward.
"""
from __future__ import annotations

import math
from typing import Mapping


class SetpointFilter:
    def __init__(self, tau_s: float = 0.03):
        if not tau_s > 0:
            raise ValueError(f"tau_s must be positive, got {tau_s}")
        self.tau_s = tau_s
        self.reset()

    def reset(self) -> None:
        """Forget the setpoints (a plant reset): the next one is applied as it is."""
        self._goal: dict[str, float] | None = None
        self._first: dict[str, float] = {}
        self._second: dict[str, float] = {}
        self._t = 0.0

    def update(self, targets: Mapping[str, float], t: float) -> None:
        """A new setpoint set arrived at time t."""
        if self._goal is None:
            self._first, self._second, self._t = dict(targets), dict(targets), t
        else:
            self._advance(t)
            for j, v in targets.items():
                self._first.setdefault(j, v)
                self._second.setdefault(j, v)
        self._goal = dict(targets)

    def _advance(self, t: float) -> None:
        dt = t - self._t
        if dt <= 0:
            return
        # exact step response of each first-order stage over dt (the goal held constant)
        a = math.exp(-dt / self.tau_s)
        for j, goal in self._goal.items():
            e1, e2 = self._first[j] - goal, self._second[j] - goal
            self._first[j] = goal + a * e1
            self._second[j] = goal + a * (e2 + e1 * dt / self.tau_s)
        self._t = t

    def sample(self, t: float) -> tuple[dict[str, float], dict[str, float]]:
        """Position targets and feed-forward velocities at time t ({} before any setpoint)."""
        if self._goal is None:
            return {}, {}
        self._advance(t)
        velocities = {j: (self._first[j] - self._second[j]) / self.tau_s for j in self._goal}
        return dict(self._second), velocities
