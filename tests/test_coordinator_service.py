"""The coordinator as a real process: control, events, motion requests, restart detection, the
yard map.

The test side plays the trajectory service's part on the wire (its liveliness token and its
motion_status answers) to see the coordinator react to a restart; the whole-stack behaviour is
measured by sim/main_job.py and sim/eval_loading.py.
"""
from __future__ import annotations

import time

from schemas import codec, keys
from tests import procs

T = codec.msgtype


def test_start_scan_restart_map(zenoh_ns, wall_config, tmp_path):
    state = tmp_path / "inventory.json"
    procs.set_in_config(wall_config, "coordinator", "autostart = false", f'state_file = "{state}"')
    zs = procs.session()
    try:
        _, motions = procs.typed_sub(zs, "motion_request")
        _, events = procs.typed_sub(zs, "cycle_events")
        _, yard_maps = procs.typed_sub(zs, "yard_map")
        control = procs.typed_pub(zs, "cycle_control")
        status = procs.typed_pub(zs, "motion_status")
        token = zs.liveliness().declare_token(keys.lookup("alive").format(service="trajectory"))
        with procs.running("services.coordinator", zsession=zs):
            control.wait_matched()
            control(T("loader_msgs/msg/CycleCommand")(header=codec.header(time.time()), command="start", cycle=0))
            look = procs.next_of(motions, lambda m: m.action == "look")
            assert procs.next_of(events, lambda e: e.to_state == "look").reason == "scanning the yard"
            # the trajectory service dies and comes back: the coordinator sends the look again
            token.undeclare()   # its liveliness subscriber sees the drop, then the return, in order
            token = zs.liveliness().declare_token(keys.lookup("alive").format(service="trajectory"))
            again = procs.next_of(motions, lambda m: m.action == "look")
            assert again.request_id != look.request_id and again.grasp.yaw == look.grasp.yaw
            retry = procs.next_of(events, lambda e: e.kind == "retry")
            assert "trajectory restarted" in retry.reason
            status(T("loader_msgs/msg/MotionStatus")(header=codec.header(time.time()), request_id=again.request_id,
                                                     action="look", phase="done", state="done", reason=""))
            assert procs.next_of(events, lambda e: e.to_state == "perceive").from_state == "look"
            # what the camera sees goes into the yard map, then the scan goes on; the frame must be
            # perceive_settle_s (0.5 s) newer than the crane coming to rest
            time.sleep(0.6)
            logs = T("loader_msgs/msg/LogArray")(header=codec.header(time.time(), "base_link"), logs=[
                T("loader_msgs/msg/Log")(id=7, pose=codec.pose((4.0, 0.5, 0.15), (0.0, 0.0, 0.0, 1.0)), roll=0.0,
                                         pitch=0.0, yaw=0.0, length=2.6, diameter=0.25, confidence=0.9,
                                         visible_fraction=1.0)])
            procs.typed_pub(zs, "logs")(logs)
            (mapped,) = procs.next_of(yard_maps, lambda m: len(m.logs) == 1).logs
            assert (mapped.pose.position.x, mapped.id) == (4.0, 1)
            assert procs.next_of(motions, lambda m: m.action == "look").request_id > again.request_id
            control(T("loader_msgs/msg/CycleCommand")(header=codec.header(time.time()), command="stop", cycle=0))
            assert procs.next_of(motions, lambda m: m.action == "stop")
            assert procs.next_of(events, lambda e: e.kind == "done").to_state == "stopped"
        token.undeclare()
    finally:
        zs.close()
