"""Killing any one service during a loading cycle, through the whole stack (the launcher).

The stack runs as real processes (plant on a single-log Table 4.3 scene, CAN bridge, perception,
clustering, rendering, grasp, trajectory, coordinator in pick mode); one service at a time is
killed with SIGKILL while the cycle waits on it, the launcher restarts it, and the cycle must then
either resume to its end (the load picked) or end with a clean abort (a "done" event with the
reason), never hang; a killed coordinator comes back idle and runs the next cycle.
"""
from __future__ import annotations

import os
import queue
import time
import uuid
from pathlib import Path

import pytest

from runtime.launcher import Stack
from schemas import codec
from runtime.client import Listener
from sim.eval_loading import reset_scene
from sim.deployment import namespace_env, run_config
from sim.scenes import table43_scene

T = codec.msgtype
ROOT = Path(__file__).resolve().parent.parent
# Each cycle kills these services in turn, each in a state where the cycle waits on it.
ROUNDS = [[("perception", "perceive"), ("grasp", "render"), ("trajectory", "execute")],
          [("can_bridge", "execute")],
          [("coordinator", "execute")]]
CYCLE_WALL_S = 45.0


def kill_and_wait_back(stack: Stack, victim: str) -> None:
    restarts = stack.processes[victim].restarts
    stack.kill(victim)
    deadline = time.monotonic() + 60.0
    while stack.processes[victim].restarts == restarts and time.monotonic() < deadline:
        time.sleep(0.1)
    assert stack.processes[victim].restarts > restarts, f"the launcher did not restart {victim}"
    stack.wait_live(victim, timeout=60.0)   # the new process's token (the old one went with it)


def start_cycle(listener: Listener) -> None:
    listener.drain("cycle_events")
    listener.put("cycle_control", T("loader_msgs/msg/CycleCommand")(
        header=codec.header(0.0), command="start", cycle=0))


def next_event(listener: Listener, predicate, wall_s: float):
    deadline = time.monotonic() + wall_s
    while time.monotonic() < deadline:
        try:
            event = listener.queues["cycle_events"].get(timeout=0.2)
        except queue.Empty:
            continue
        if predicate(event):
            return event
    return None


@pytest.mark.slow
def test_cycle_resumes_or_aborts_cleanly_when_any_one_service_is_killed(tmp_path, monkeypatch):
    # the shipped grasp weights, or (until they land) a checkpoint named by $LOADER_TEST_GRASP_WEIGHTS
    weights = os.environ.get("LOADER_TEST_GRASP_WEIGHTS", "")
    if not weights and not (ROOT / "models" / "grasp" / "weights" / "ours.pt").exists():
        pytest.skip("the grasp network's weights (models/grasp/weights/ours.pt) are not shipped yet")
    for name, value in namespace_env(f"test-{uuid.uuid4().hex[:10]}").items():
        monkeypatch.setenv(name, value)
    config = run_config(tmp_path / "stack.toml", {
        "plant": {"speed": 4.0, "scene": "table43_01"},
        "cameras": {"grapple_rate_hz": 0.0, "width": 320, "height": 180},
        # sim-time step timeouts long enough for a restart (a quarter of that in wall time at speed 4)
        "coordinator": {"mode": "pick", "autostart": False, "max_failed_cycles": 1,
                        "timeouts_s": {"home": 80.0, "look": 80.0, "perceive": 80.0, "cluster": 80.0, "render": 80.0,
                                       "grasp": 80.0, "execute": 120.0, "face": 120.0, "verify": 80.0, "unload": 120.0,
                                       "release": 120.0}},
        "rendering": {"render_on_target": False},
        # a restarted trajectory service waits this long (sim time) for the bridge's joint_states:
        # config/sim.toml's 30 s is 7.5 s of wall time at speed 4, which a service just restarted on
        # a loaded 2-core host missed once ("execute refused: no fresh joint_states ... within 30 s")
        "trajectory": {"joint_states_wait_s": 80.0},
        **({"grasp": {"weights": weights}} if weights else {}),
    })
    with Stack(config=str(config), exclude=["recorder", "counting"],
               log_dir=tmp_path / "logs", echo=lambda *_: None) as stack:
        listener = Listener(stack.session, latest=("sim_clock", "sim_truth_logs"), queued=("cycle_events",))
        try:
            outcomes = {}
            for victims in ROUNDS:
                reset_scene(listener, table43_scene(1, 0, 0), 0)
                start_cycle(listener)
                for victim, state in victims:
                    entered = next_event(listener, lambda e: e.to_state == state and e.kind == "transition",
                                         CYCLE_WALL_S)
                    assert entered is not None, f"the cycle never reached {state} (before killing {victim})"
                    kill_and_wait_back(stack, victim)
                if victims[-1][0] == "coordinator":
                    # back idle: the cycle it was running is gone (the trajectory service still
                    # finishes the lift it was given); a fresh scene's cycle runs to its end
                    reset_scene(listener, table43_scene(1, 0, 0), 0)
                    start_cycle(listener)
                done = next_event(listener, lambda e: e.kind == "done", CYCLE_WALL_S + 30.0)
                killed = ", ".join(f"{v} in {st}" for v, st in victims)
                assert done is not None, f"after killing {killed} the cycle neither ended nor aborted"
                assert done.reason, f"after killing {killed} the cycle ended without a reason"
                outcomes[killed] = done.reason
            # an abort with its reason is clean, but after a restart the cycle should resume
            assert all(reason.startswith("picked") for reason in outcomes.values()), \
                "; ".join(f"after killing {killed}: {reason}" for killed, reason in outcomes.items())
        finally:
            listener.close()
