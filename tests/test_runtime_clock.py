"""Timers on the service clock when that clock jumps (issue 14, defect 1).

A plant restart sends loader/sim/clock back to 0; on a real crane an NTP correction can step the
wall clock back or ahead. Every `Service.every` timer (the coordinator's tick, the trajectory's
setpoint stream, the grasp expiry) must keep ticking after a step back and must not burst after a
step ahead. These tests drive a real `Service`: its own Zenoh session and config file, the sim
clock fed over Zenoh by rosgraph_msgs/Clock messages exactly as the plant publishes them.
"""
from __future__ import annotations

import threading
import time
import types

import numpy as np
import pytest

from runtime import Service
from runtime import clock as clock_module
from schemas import codec
from tests import procs

PERIOD = 0.5  # s of service-clock time between ticks


def build_service(config) -> Service:
    """A real Service, built off the main thread so that it installs no signal handlers in pytest."""
    box: dict = {}

    def build() -> None:
        try:
            box["svc"] = Service("timer_probe", argv=["--config", str(config)])
        except BaseException as exc:  # noqa: BLE001 - re-raised on the test's thread
            box["error"] = exc

    thread = threading.Thread(target=build)
    thread.start()
    thread.join(60)
    if "error" in box:
        raise box["error"]
    assert "svc" in box, "the service was not built within 60 s"
    return box["svc"]


class Ticks:
    """A timer callback that records the service-clock time of every tick."""

    def __init__(self, clock):
        self.clock = clock
        self.times: list[float] = []
        self.cond = threading.Condition()

    def __call__(self) -> None:
        with self.cond:
            self.times.append(self.clock.now())
            self.cond.notify_all()

    def wait_for(self, count: int, timeout: float) -> None:
        with self.cond:
            if not self.cond.wait_for(lambda: len(self.times) >= count, timeout):
                raise AssertionError(f"{len(self.times)} ticks within {timeout} s, expected {count}: "
                                     f"{self.times[-5:]}")

    def between(self, lo: float, hi: float, since: int = 0) -> list[float]:
        with self.cond:
            return [t for t in self.times[since:] if lo <= t <= hi]


def test_timer_keeps_ticking_when_the_sim_clock_goes_back_and_does_not_burst_ahead(zenoh_ns, tmp_path):
    config = tmp_path / "sim.toml"
    config.write_text((procs.ROOT / "config" / "sim.toml").read_text())  # [clock] source = "sim"
    svc = build_service(config)
    z = procs.session()
    try:
        assert svc.clock.source == "sim"
        put = procs.typed_pub(z, "sim_clock")
        Clock = codec.msgtype("rosgraph_msgs/msg/Clock")

        def clock_to(t: float, timeout: float = 10.0) -> None:
            """Publish the plant's clock at t and wait until the service follows it."""
            deadline = time.monotonic() + timeout
            while True:
                put(Clock(clock=codec.stamp(t)))
                settle = time.monotonic() + 0.05
                while time.monotonic() < settle:
                    if abs(svc.clock.now() - t) < 1e-6:
                        time.sleep(0.01)  # the timer thread's turn
                        return
                    time.sleep(0.002)
                if time.monotonic() > deadline:
                    raise AssertionError(f"the service's clock reads {svc.clock.now()}, not {t}, after {timeout} s")

        def run(start: float, stop: float, step: float = 0.1) -> None:
            for t in np.arange(start, stop + step / 2, step):
                clock_to(round(float(t), 6))

        clock_to(1.0, timeout=30.0)            # the subscription is routed
        ticks = Ticks(svc.clock)
        svc.every(PERIOD, ticks, name="probe")
        run(1.0, 5.0)                          # 4 s of sim time: about 8 ticks
        assert 6 <= len(ticks.between(1.0, 5.0)) <= 9, ticks.times

        # a step ahead (5 s -> 102 s): a tick or two, not the ~194 missed ones in a burst
        n = len(ticks.times)
        clock_to(102.0)
        time.sleep(0.3)
        burst = ticks.between(102.0, 102.0, since=n)
        assert len(burst) <= 2, f"{len(burst)} ticks at once after a forward step"
        run(102.0, 104.0)
        assert 3 <= len(ticks.between(102.0, 104.0, since=n)) <= 6, ticks.times[n:]

        # the plant restarts: its clock goes back to 0, then 10 s of sim time pass
        n = len(ticks.times)
        run(0.0, 10.0)
        after = ticks.between(0.0, 10.0, since=n)
        expected = 10.0 / PERIOD
        assert len(after) >= 0.6 * expected, (
            f"{len(after)} ticks over 10 s of sim time after the clock went back to 0 "
            f"(expected about {expected:.0f}); ticks since: {ticks.times[n:]}")
        assert len(after) <= expected + 2, after
        assert after[0] <= 4 * PERIOD, after   # re-armed at once, not at 104.5 s
    finally:
        svc.close()
        z.close()


def test_timer_keeps_ticking_when_the_wall_clock_steps_back_or_ahead(zenoh_ns, wall_config, monkeypatch):
    # an NTP step, as the runtime's WallClock sees it: time.time() jumps, the monotonic clock does not
    offset = [0.0]
    real_time = time.time
    monkeypatch.setattr(clock_module, "time", types.SimpleNamespace(time=lambda: real_time() + offset[0]))
    svc = build_service(wall_config)
    period = 0.2
    try:
        assert svc.clock.source == "wall"
        ticks = Ticks(svc.clock)
        svc.every(period, ticks, name="probe")
        ticks.wait_for(3, timeout=10)

        offset[0] = -3600.0                    # the clock steps back an hour
        n = len(ticks.times)
        ticks.wait_for(n + 5, timeout=10)      # stalled for an hour before the fix
        assert all(t < real_time() - 3000 for t in ticks.times[n + 1:])

        offset[0] = 3600.0                     # and an hour ahead: no burst of 36000 ticks
        n = len(ticks.times)
        ticks.wait_for(n + 5, timeout=10)
        time.sleep(0.1)
        ahead = ticks.times[n:]
        assert len(ahead) <= 5 + 3, f"{len(ahead)} ticks in about {5 * period} s after a forward step"
        assert np.diff(ahead[1:]).min() > 0.5 * period, ahead
    finally:
        svc.close()


def test_the_sim_clock_waits_for_its_first_message_and_gives_up_when_the_service_stops():
    stopping = threading.Event()
    clock = clock_module.SimClock(stopping)
    threading.Timer(0.2, clock.advance, args=(500.0,)).start()
    started = time.monotonic()
    assert clock.wait_started() and clock.now() == 500.0
    assert time.monotonic() - started >= 0.15
    assert clock.wait_started()   # once started, at once
    idle = clock_module.SimClock(stopping)
    threading.Timer(0.2, stopping.set).start()
    assert not idle.wait_started()
    assert clock_module.WallClock(threading.Event()).wait_started()
