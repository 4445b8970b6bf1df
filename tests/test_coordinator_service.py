"""The coordinator as a real process: control, events, motion requests, restart detection.

The test side plays the trajectory service's part on the wire (its liveliness token and its
motion_status answers) to see the coordinator react to a restart; the whole-stack behaviour is
measured by sim/main_job.py and sim/eval_loading.py.
"""
from __future__ import annotations

import queue
import time

from schemas import codec, keys
from tests import procs

T = codec.msgtype


def next_of(inbox, pred, timeout=10.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            msg = inbox.get(timeout=0.2)
        except queue.Empty:
            continue
        if pred(msg):
            return msg
    raise AssertionError("timed out")


def test_start_home_restart_resume(zenoh_ns, wall_config, tmp_path):
    state = tmp_path / "inventory.json"
    wall_config.write_text(wall_config.read_text().replace(
        "autostart = true", f'autostart = false\nstate_file = "{state}"'))
    zs = procs.session()
    try:
        _, motions = procs.typed_sub(zs, "motion_request")
        _, events = procs.typed_sub(zs, "cycle_events")
        _, commands = procs.typed_sub(zs, "cycle_command")
        control = procs.typed_pub(zs, "cycle_control")
        status = procs.typed_pub(zs, "motion_status")
        token = zs.liveliness().declare_token(keys.lookup("alive").format(service="trajectory"))
        with procs.running("services.coordinator", zsession=zs):
            time.sleep(0.5)
            control(T("loader_msgs/msg/CycleCommand")(header=codec.header(time.time()), command="start", cycle=0))
            home = next_of(motions, lambda m: m.action == "home")
            assert next_of(events, lambda e: e.to_state == "home").reason == "start"
            # the trajectory service dies and comes back: the coordinator sends home again
            token.undeclare()
            time.sleep(0.3)
            token = zs.liveliness().declare_token(keys.lookup("alive").format(service="trajectory"))
            again = next_of(motions, lambda m: m.action == "home")
            assert again.request_id != home.request_id
            retry = next_of(events, lambda e: e.kind == "retry")
            assert "trajectory restarted" in retry.reason
            status(T("loader_msgs/msg/MotionStatus")(header=codec.header(time.time()), request_id=again.request_id,
                                                     action="home", phase="done", state="done", reason=""))
            assert next_of(events, lambda e: e.to_state == "perceive").from_state == "home"
            assert next_of(commands, lambda c: c.command == "start").cycle == 1
            control(T("loader_msgs/msg/CycleCommand")(header=codec.header(time.time()), command="stop", cycle=0))
            assert next_of(motions, lambda m: m.action == "stop")
            assert next_of(events, lambda e: e.kind == "done").to_state == "stopped"
        token.undeclare()
    finally:
        zs.close()
