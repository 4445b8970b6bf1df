"""The one clock: wall time on a real crane, the plant's published sim clock in simulation.

Services ask `clock.now()` and `clock.sleep(dt)`; with source = "sim" both follow loader/sim/clock,
so the whole stack (watchdogs included) runs as fast as the plant does.
"""
from __future__ import annotations

import threading
import time


class WallClock:
    source = "wall"

    def __init__(self, stopping: threading.Event):
        self._stopping = stopping

    def now(self) -> float:
        return time.time()

    def sleep_until(self, t: float) -> bool:
        """Wait until time t; False if the service is stopping.

        The wait runs on the monotonic clock: if the wall clock steps (NTP), it may return
        before or after t on the new wall time; `Service.every` re-arms on such a step.
        """
        remaining = t - time.time()
        return not self._stopping.wait(remaining) if remaining > 0 else not self._stopping.is_set()

    def sleep(self, dt: float) -> bool:
        return self.sleep_until(self.now() + dt)

    def wait_started(self) -> bool:
        """The wall clock always runs: True unless the service is stopping."""
        return not self._stopping.is_set()


class SimClock:
    """Time from the plant's clock messages; before the first message it reads 0."""

    source = "sim"

    def __init__(self, stopping: threading.Event):
        self._stopping = stopping
        self._now = 0.0
        self._started = False  # a first clock message has arrived
        self._backsteps = 0  # times the clock went back (a plant restart)
        self._cond = threading.Condition()

    def advance(self, t: float) -> None:
        with self._cond:
            if t < self._now:  # a reset plant goes back in time: follow it, wake every sleeper
                self._backsteps += 1
            self._now = t
            self._started = True
            self._cond.notify_all()

    def now(self) -> float:
        return self._now

    def sleep_until(self, t: float) -> bool:
        """Wait until time t; False if the service is stopping.

        Returns early (True, before t) when the clock goes back meanwhile: a deadline taken
        before a plant restart may lie far in the new future, so the caller must look again.
        """
        with self._cond:
            backsteps = self._backsteps
            while self._now < t and self._backsteps == backsteps and not self._stopping.is_set():
                # wake up regularly so a stopped plant does not block shutdown
                self._cond.wait(0.05)
        return not self._stopping.is_set()

    def sleep(self, dt: float) -> bool:
        return self.sleep_until(self.now() + dt)

    def wait_started(self) -> bool:
        """Wait for the first clock message; False if the service is stopping.

        A service restarted mid-run reads 0 until then and jumps to the plant's time at the first
        message, so a wait timed on the clock from before it would count the whole run as waited
        (a restarted trajectory service refused its first motion at once: "no fresh joint_states
        within 80 s").
        """
        with self._cond:
            while not self._started and not self._stopping.is_set():
                self._cond.wait(0.05)
        return not self._stopping.is_set()

    def wake(self) -> None:
        with self._cond:
            self._cond.notify_all()
