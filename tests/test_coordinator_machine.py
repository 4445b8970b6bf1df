"""The loading-cycle state machine, driven by a scripted stream of real (CDR-typed) messages."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from schemas import codec
from services.coordinator.machine import (CycleCommandOut, CycleMachine, Event, Inventory,
                                          MotionCommand, RenderCommand)
from services.coordinator.settings import Settings

T = codec.msgtype


def log(x, y, z=0.15, i=0):
    return T("loader_msgs/msg/Log")(
        id=i, pose=codec.pose((x, y, z), (0.0, 0.0, 0.0, 1.0)), roll=0.0, pitch=0.0, yaw=0.0,
        length=2.5, diameter=0.25, confidence=0.9, visible_fraction=1.0)


def logs_msg(t, positions):
    return T("loader_msgs/msg/LogArray")(header=codec.header(t, "base_link"),
                                         logs=[log(*p, i=k) for k, p in enumerate(positions)])


def clusters_msg(t, positions):
    logs = [log(*p, i=k) for k, p in enumerate(positions)]
    if not logs:
        return T("loader_msgs/msg/LogClusters")(header=codec.header(t), clusters=[], target_index=-1)
    c = np.mean([p[:2] for p in positions], axis=0)
    cluster = T("loader_msgs/msg/LogCluster")(
        id=0, centre=T("geometry_msgs/msg/Point")(x=float(c[0]), y=float(c[1]), z=0.15),
        distance_to_base=float(np.hypot(*c)), logs=logs)
    return T("loader_msgs/msg/LogClusters")(header=codec.header(t), clusters=[cluster], target_index=0)


def depth_msg(t, request_id):
    return T("loader_msgs/msg/VirtualDepth")(
        header=codec.header(t), depth=codec.image_from_array(np.zeros((2, 2), np.float32), "32FC1", t),
        info=codec.camera_info(2, 2, 1.0, 1.0, 1.0, 1.0, t, "virtual"),
        camera_pose=codec.pose((0, 0, 3), (0, 0, 0, 1)), cluster_id=0, view_index=0, view_count=1,
        request_id=request_id)


def grasp_msg(t, request_id, x=4.0, y=0.5, z=0.15, yaw=0.3):
    return T("loader_msgs/msg/Grasp")(
        header=codec.header(t), position=T("geometry_msgs/msg/Point")(x=x, y=y, z=z), yaw=yaw,
        quality=0.9, image_x=150.0, image_y=150.0, image_angle=0.0, image_length=40.0,
        cluster_id=0, request_id=request_id)


def status_msg(t, request_id, state, phase="done", reason=""):
    return T("loader_msgs/msg/MotionStatus")(header=codec.header(t), request_id=request_id,
                                             action="", phase=phase, state=state, reason=reason)


def grapple_msg(t, count, confidence=0.9):
    return T("loader_msgs/msg/GrappleState")(header=codec.header(t), opening_cm=-60.0,
                                             opening_confidence=0.9, log_count=count,
                                             count_confidence=confidence,
                                             count_probabilities=np.zeros(0))


class Script:
    """Drives a machine and collects everything it asks for."""

    def __init__(self, **settings):
        self.m = CycleMachine(Settings(**settings))
        self.t = 0.0
        self.out: list = []

    def feed(self, actions):
        self.out += actions
        return actions

    def advance(self, dt=1.0):
        self.t += dt
        return self.feed(self.m.tick(self.t))

    def motions(self):
        return [a for a in self.out if isinstance(a, MotionCommand)]

    def events(self, kind=None):
        return [a for a in self.out if isinstance(a, Event) and (kind is None or a.kind == kind)]

    def last_motion(self):
        return self.motions()[-1]

    def finish_motion(self, state="done", reason=""):
        self.t += 5.0
        return self.feed(self.m.on_motion_status(status_msg(self.t, self.last_motion().request_id,
                                                            state, reason=reason), self.t))

    def perceive(self, positions):
        self.t += 1.0
        self.feed(self.m.on_logs(logs_msg(self.t, positions), self.t))
        return self.feed(self.m.on_clusters(clusters_msg(self.t, positions), self.t))

    def render_and_grasp(self, **grasp):
        render = [a for a in self.out if isinstance(a, RenderCommand)][-1]
        self.t += 0.1
        self.feed(self.m.on_virtual_depth(depth_msg(self.t, render.request_id), self.t))
        self.t += 0.1
        return self.feed(self.m.on_grasp(grasp_msg(self.t, render.request_id, **grasp), self.t))

    def one_cycle(self, positions, held=1):
        self.perceive(positions)
        self.render_and_grasp()
        self.finish_motion()                       # grasp executed and lifted
        self.t += 1.0
        self.feed(self.m.on_grapple_state(grapple_msg(self.t, held), self.t))
        self.finish_motion()                       # unloaded


def test_two_cycles_then_the_area_is_clear():
    s = Script()
    s.feed(s.m.start(s.t))
    assert s.m.state == "home" and s.last_motion().action == "home"
    s.finish_motion()
    s.one_cycle([(4.0, 0.5), (4.5, 0.8)], held=2)
    s.one_cycle([(5.0, -1.0)], held=1)
    assert s.m.state == "perceive"
    for _ in range(2):
        s.t += 1.0
        s.feed(s.m.on_logs(logs_msg(s.t, []), s.t))
    assert s.m.state == "done" and "area clear" in s.m.finish_reason
    assert [m.action for m in s.motions()] == ["home", "grasp", "unload", "grasp", "unload"]
    transitions = [(e.from_state, e.to_state) for e in s.events("transition")]
    assert transitions[:9] == [("idle", "home"), ("home", "perceive"), ("perceive", "cluster"),
                               ("cluster", "render"), ("render", "grasp"), ("grasp", "execute"),
                               ("execute", "verify"), ("verify", "unload"), ("unload", "tally")]
    inv = s.m.inventory
    assert (inv.cycles, inv.grasps_attempted, inv.grasps_succeeded, inv.logs_loaded) == (2, 2, 2, 3)
    assert len(inv.cycle_times) == 2 and all(t > 0 for t in inv.cycle_times)
    starts = [a.cycle for a in s.out if isinstance(a, CycleCommandOut) and a.command == "start"]
    assert starts == [1, 2, 3]
    # every grasp motion carries the grasp it was given
    assert s.motions()[1].grasp.position.x == pytest.approx(4.0)


def test_stale_camera_frames_are_not_used():
    s = Script(perceive_settle_s=0.5)
    s.feed(s.m.start(s.t))
    s.finish_motion()
    entered = s.t
    s.feed(s.m.on_logs(logs_msg(entered - 1.0, [(4.0, 0.0)]), entered + 0.1))
    assert s.m.state == "perceive"
    s.feed(s.m.on_logs(logs_msg(entered + 0.6, [(4.0, 0.0)]), entered + 0.7))
    assert s.m.state == "cluster"


def test_timeouts_retry_then_abort_and_start_over():
    s = Script(max_retries=2)
    s.feed(s.m.start(s.t))
    s.finish_motion()
    s.perceive([(4.0, 0.5)])
    assert s.m.state == "render"
    renders_before = len([a for a in s.out if isinstance(a, RenderCommand)])
    for _ in range(3):
        s.advance(s.m.settings.timeouts_s["render"] + 0.5)
    renders = [a for a in s.out if isinstance(a, RenderCommand)]
    assert len(renders) - renders_before == 2        # two retries, fresh request ids
    assert len({r.request_id for r in renders}) == len(renders)
    assert [e.attempt for e in s.events("retry")] == [1, 2]
    (abort,) = s.events("abort")
    assert abort.from_state == "render" and "timeout" in abort.reason and abort.to_state == "home"
    assert s.m.state == "home" and s.last_motion().action == "home"
    s.finish_motion()
    assert s.m.state == "perceive" and s.m.cycle == 2


def test_unreachable_grasp_aborts_the_cycle_with_the_reason():
    s = Script()
    s.feed(s.m.start(s.t))
    s.finish_motion()
    s.perceive([(9.0, 0.0)])
    s.render_and_grasp(x=9.0, y=0.0)
    s.finish_motion("refused", "grasp point (9.00, 0.00, 0.15) unreachable: beyond the 7.0 m reach")
    (abort,) = s.events("abort")
    assert abort.from_state == "execute" and "unreachable" in abort.reason
    assert s.m.state == "home" and s.m.inventory.grasps_attempted == 1


def test_a_restarted_trajectory_service_resumes_the_grasp():
    s = Script()
    s.feed(s.m.start(s.t))
    s.finish_motion()
    s.perceive([(4.0, 0.5)])
    s.render_and_grasp()
    first = s.last_motion()
    s.t += 2.0
    s.feed(s.m.on_service_back("perception", s.t))     # not what execute depends on
    assert s.last_motion() is first
    s.feed(s.m.on_service_back("trajectory", s.t))
    again = s.last_motion()
    assert again.action == "grasp" and again.request_id != first.request_id
    assert again.grasp is first.grasp
    # the dead instance's late status for the old request is ignored
    s.feed(s.m.on_motion_status(status_msg(s.t, first.request_id, "done"), s.t))
    assert s.m.state == "execute"
    s.finish_motion()
    assert s.m.state == "verify" and s.m.inventory.grasps_attempted == 1
    (retry,) = s.events("retry")
    assert "trajectory restarted" in retry.reason


def test_failed_motion_is_retried():
    s = Script()
    s.feed(s.m.start(s.t))
    s.finish_motion()
    s.perceive([(4.0, 0.5)])
    s.render_and_grasp()
    s.finish_motion("failed", "descend: joints did not reach the setpoint")
    assert s.m.state == "execute" and s.last_motion().action == "grasp"
    assert len([m for m in s.motions() if m.action == "grasp"]) == 2


def test_empty_grapple_goes_home_and_repeated_misses_stop_loading():
    s = Script(max_failed_cycles=2)
    s.feed(s.m.start(s.t))
    s.finish_motion()
    for k in range(2):
        s.perceive([(4.0, 0.5)])
        s.render_and_grasp()
        s.finish_motion()
        s.t += 1.0
        s.feed(s.m.on_grapple_state(grapple_msg(s.t, 1, confidence=0.2), s.t))   # not trusted
        assert s.m.state == "verify"
        s.feed(s.m.on_grapple_state(grapple_msg(s.t, 0), s.t))
        if k == 0:
            assert s.m.state == "home"
            s.finish_motion()
    assert s.m.state == "done" and "giving up after 2" in s.m.finish_reason
    assert [e.reason for e in s.events("abort")] == ["grasp missed: no log held (grapple_state)"] * 2
    assert s.m.inventory.grasps_succeeded == 0 and s.m.inventory.grasps_attempted == 2


def test_verification_by_re_perception_counts_the_logs_gone_from_the_pile():
    s = Script(verify_source="perception")
    s.feed(s.m.start(s.t))
    s.finish_motion()
    s.perceive([(4.0, 0.5), (4.3, 0.6), (4.1, 0.2)])
    s.render_and_grasp()
    s.finish_motion()
    s.t += 1.0
    # one log still on the ground, one hanging in the grapple (high), one gone from view
    s.feed(s.m.on_logs(logs_msg(s.t, [(4.0, 0.5, 0.15), (4.2, 0.4, 2.1)]), s.t))
    assert s.m.state == "unload" and s.m.held == 2


def test_pick_mode_ends_after_the_lift_without_unloading():
    s = Script(mode="pick")
    s.feed(s.m.start(s.t))
    s.finish_motion()
    s.perceive([(4.0, 0.5)])
    s.render_and_grasp()
    s.finish_motion()
    assert s.m.state == "done" and s.m.finish_reason.startswith("picked")
    assert [m.action for m in s.motions()] == ["home", "grasp"]
    s.feed(s.m.start(s.t))                  # the next attempt
    assert s.m.state == "home"


def test_stop_pause_resume():
    s = Script()
    s.feed(s.m.start(s.t))
    s.finish_motion()
    s.perceive([(4.0, 0.5)])
    s.render_and_grasp()
    s.feed(s.m.pause(s.t))
    assert s.m.state == "paused" and s.last_motion().action == "stop"
    s.advance(500.0)                         # no timeouts while paused
    assert s.m.state == "paused"
    s.feed(s.m.resume(s.t))
    assert s.m.state == "execute" and s.last_motion().action == "grasp"
    s.feed(s.m.stop(s.t))
    assert s.m.state == "stopped" and s.last_motion().action == "stop"
    assert s.events("done")[-1].reason == "stopped by operator"


def test_non_finite_grasp_is_retried():
    s = Script()
    s.feed(s.m.start(s.t))
    s.finish_motion()
    s.perceive([(4.0, 0.5)])
    s.render_and_grasp(x=float("nan"))
    assert s.m.state == "grasp" and "not finite" in s.events("retry")[-1].reason
    assert len([a for a in s.out if isinstance(a, RenderCommand)]) == 2
    s.render_and_grasp()
    assert s.m.state == "execute"


def test_settings_are_checked():
    with pytest.raises(ValueError, match="timeouts_s lacks"):
        Settings(timeouts_s={"home": 1.0})
    with pytest.raises(ValueError):
        Settings(max_failed_cycles=0)


def test_inventory_survives_as_given():
    inv = Inventory(cycles=3, grasps_attempted=4, grasps_succeeded=3, logs_loaded=5, cycle_times=[1, 2, 3])
    m = CycleMachine(Settings(), dataclasses.replace(inv))
    assert m.cycle == 3 and m.inventory.logs_loaded == 5
