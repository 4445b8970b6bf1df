"""The loading-cycle state machine, driven by a scripted stream of real (CDR-typed) messages."""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from schemas import codec
from crane import description as desc
from services.coordinator.machine import (CycleMachine, Event, Inventory, MapUpdate, MotionCommand,
                                          RenderCommand, fused_count)
from services.coordinator import state_file
from services.coordinator.settings import Settings

T = codec.msgtype


def log(x, y, z=0.15, i=0, pitch=0.0):
    return T("loader_msgs/msg/Log")(
        id=i, pose=codec.pose((x, y, z), (0.0, 0.0, 0.0, 1.0)), roll=0.0, pitch=pitch, yaw=0.0,
        length=2.5, diameter=0.25, confidence=0.9, visible_fraction=1.0)


def logs_msg(t, positions):
    return T("loader_msgs/msg/LogArray")(header=codec.header(t, "base_link"),
                                         logs=[log(*p[:3], i=k, pitch=p[3] if len(p) > 3 else 0.0)
                                               for k, p in enumerate(positions)])


def depth_msg(t, request_id):
    return T("loader_msgs/msg/VirtualDepth")(
        header=codec.header(t), depth=codec.image_from_array(np.zeros((2, 2), np.float32), "32FC1", t),
        info=codec.camera_info(2, 2, 1.0, 1.0, 1.0, 1.0, t, "virtual"),
        camera_pose=codec.pose((0, 0, 3), (0, 0, 0, 1)), cluster_id=0, view_index=0, view_count=1,
        request_id=request_id)


def grasp_msg(t, request_id, x=4.0, y=0.5, z=0.15, yaw=0.3, quality=0.9):
    return T("loader_msgs/msg/Grasp")(
        header=codec.header(t), position=T("geometry_msgs/msg/Point")(x=x, y=y, z=z), yaw=yaw,
        quality=quality, image_x=150.0, image_y=150.0, image_angle=0.0, image_length=40.0,
        cluster_id=0, request_id=request_id)


def status_msg(t, request_id, state, phase="done", reason=""):
    return T("loader_msgs/msg/MotionStatus")(header=codec.header(t), request_id=request_id,
                                             action="", phase=phase, state=state, reason=reason)


def grapple_msg(t, count, confidence=0.98, opening=-60.0, classes=5, probabilities=None):
    """A counting network of `classes` classes (0 .. classes-1 logs) sure of `count` (or with these
    class probabilities)."""
    if probabilities is None:
        probabilities = np.full(classes, (1.0 - confidence) / (classes - 1))
        probabilities[min(count, classes - 1)] = confidence
    probabilities = np.asarray(probabilities, float)
    return T("loader_msgs/msg/GrappleState")(header=codec.header(t), opening_cm=opening,
                                             opening_confidence=0.9, log_count=count,
                                             count_confidence=confidence,
                                             count_probabilities=probabilities)


class Script:
    """Drives a machine and collects everything it asks for; `yard` is the world its crane camera
    sees: the logs in view of the current slew (the coverage model) come back from each look."""

    def __init__(self, yard=(), **settings):
        self.m = CycleMachine(Settings(**{"verify_frames": 1, **settings}))
        self.t = 0.0
        self.out: list = []
        self.yard = list(yard)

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

    def last_map(self):
        return [a for a in self.out if isinstance(a, MapUpdate)][-1].message

    def finish_motion(self, state="done", reason=""):
        self.t += 5.0
        motion = self.last_motion()
        if motion.action == "look" and state == "done":
            self.m.on_slew(motion.yaw)
        return self.feed(self.m.on_motion_status(status_msg(self.t, motion.request_id,
                                                            state, reason=reason), self.t))

    def lower(self):
        """Finish the unload: a load staged over the bunk is looked at there (no frame comes: it is
        lowered where planned) and then lowered."""
        self.finish_motion()
        if self.m.place == "look":
            self.advance(self.m.settings.perceive_settle_s + self.m.settings.place_look_s + 0.1)
            assert self.m.state == "unload" and self.last_motion().action == "unload", self.m.state
            self.finish_motion()

    def in_view(self):
        pts = np.array([[x, y, 0.0] for x, y, *_ in self.yard]).reshape(-1, 3)
        seen = self.m.map.coverage.visible(pts, self.m.slew) if len(pts) else []
        return [p for p, ok in zip(self.yard, seen) if ok]

    def look(self):
        """Finish the look motion in progress and show the camera what it sees from there."""
        assert self.m.state == "look", self.m.state
        self.finish_motion()
        self.t += 1.0
        return self.feed(self.m.on_logs(logs_msg(self.t, self.in_view()), self.t))

    def looks_until(self, state="cluster", limit=12):
        for _ in range(limit):
            if self.m.state != "look":
                break
            self.look()
        assert self.m.state == state, self.m.state

    def cluster(self):
        """Clustering of the published map: every mapped log in one pile."""
        yard_map = self.last_map()
        logs = list(yard_map.logs)
        c = np.mean([[l.pose.position.x, l.pose.position.y] for l in logs], axis=0)
        cluster = T("loader_msgs/msg/LogCluster")(
            id=0, centre=T("geometry_msgs/msg/Point")(x=float(c[0]), y=float(c[1]), z=0.15),
            distance_to_base=float(np.hypot(*c)), logs=logs)
        msg = T("loader_msgs/msg/LogClusters")(header=yard_map.header, clusters=[cluster], target_index=0)
        self.t += 0.2
        return self.feed(self.m.on_clusters(msg, self.t))

    def scan(self):
        """Start loading and show the camera the yard from every view of the scan."""
        self.feed(self.m.start(self.t))
        self.looks_until("cluster")

    def aim(self, target):
        """Cluster the map, render, and get a grasp at `target` (x, y)."""
        self.cluster()
        return self.render_and_grasp(x=target[0], y=target[1])

    def render_and_grasp(self, **grasp):
        render = [a for a in self.out if isinstance(a, RenderCommand)][-1]
        self.t += 0.1
        self.feed(self.m.on_virtual_depth(depth_msg(self.t, render.request_id), self.t))
        self.t += 0.1
        return self.feed(self.m.on_grasp(grasp_msg(self.t, render.request_id, **grasp), self.t))

    def count(self, held, opening=-60.0, classes=5, probabilities=None):
        self.t += 1.0
        return self.feed(self.m.on_grapple_state(grapple_msg(self.t, held, opening=opening, classes=classes,
                                                             probabilities=probabilities), self.t))

    def lift_and_face(self, target):
        self.render_and_grasp(x=target[0], y=target[1])
        self.finish_motion()                       # grasp executed and lifted
        assert self.m.state == "verify" and self.last_motion().action == "face"
        self.finish_motion()                       # the load turned to the camera

    def counted(self, target, held):
        """From the start: scan, cluster, grasp `target`, face the camera and count `held`."""
        self.scan()
        self.cluster()
        self.lift_and_face(target)
        self.count(held)

    def miss(self):
        """The count says nothing is held: the tongs open over the pile before anything else."""
        self.count(0)
        assert self.m.state == "release" and self.last_motion().action == "release", self.m.state
        self.finish_motion()

    def load(self, target, held=1, classes=5, probabilities=None):
        """One cycle from the cluster step: grasp `target` (x, y), lift, face, count (a network of
        `classes` classes), carry over the bunk, release."""
        self.cluster()
        self.lift_and_face(target)
        self.count(held, classes=classes, probabilities=probabilities)
        assert self.m.state == "unload", self.m.state
        self.yard = [p for p in self.yard if np.hypot(p[0] - target[0], p[1] - target[1]) > 0.05]
        self.lower()                               # lowered over the bunk, still held
        assert self.m.state == "release" and self.last_motion().action == "release", self.m.state
        self.finish_motion()                       # released


def counting_checks(script):
    """The check events about the count (not about where the load was placed)."""
    return [e for e in script.events("check") if "off its centre" not in e.reason and "over the bunk" not in e.reason]


def at_bearing(deg, r=4.5):
    b = np.radians(deg)
    return (-0.06 + r * np.cos(b), r * np.sin(b))


def test_scan_then_load_every_log_then_the_area_is_clear():
    a, b, c = at_bearing(5.0), at_bearing(12.0, 5.0), at_bearing(60.0)
    s = Script(yard=[a, b, c])
    s.feed(s.m.start(s.t))
    plan = [m.yaw for m in s.motions()]
    assert s.m.state == "look" and s.last_motion().action == "look"
    s.looks_until("cluster")
    looks = [m.yaw for m in s.motions() if m.action == "look"]
    assert len(looks) >= 2 and looks[0] == plan[0]
    assert len(s.last_map().logs) == 3
    s.load(a, held=1)
    unload = [m for m in s.motions() if m.action == "unload"][-1]
    bx, by = desc.BUNK.centre
    assert abs(unload.point[0] - bx) < 0.5 and abs(unload.point[1] - by) < 0.9   # a place on the bed
    assert s.m.state == "look"                     # it looks again where it grasped
    s.looks_until("cluster")
    s.load(b, held=2)
    s.looks_until("cluster")
    s.load(c, held=1)
    s.looks_until("done")
    assert "area clear" in s.m.finish_reason
    assert any("a last sweep of the whole yard" in e.reason for e in s.events())
    inv = s.m.inventory
    assert (inv.cycles, inv.grasps_attempted, inv.grasps_succeeded, inv.logs_loaded) == (3, 3, 3, 4)
    assert len(inv.cycle_times) == 3 and all(t > 0 for t in inv.cycle_times)
    assert s.last_map().area_clear and not s.last_map().logs
    motions = s.motions()   # the unloads that the tongs opened after (a pair is lowered in two)
    drops = [m.point for m, then in zip(motions, motions[1:]) if m.action == "unload" and then.action == "release"]
    assert len(drops) == 3 and len({(round(p[1], 2), round(p[2], 2)) for p in drops}) == 3   # three places


def test_a_pile_60_deg_off_the_home_bearing_is_found():
    for deg in (60.0, -60.0):
        s = Script(yard=[at_bearing(deg)])
        s.feed(s.m.start(s.t))
        s.looks_until("cluster")
        (found,) = s.last_map().logs
        assert np.hypot(found.pose.position.x - at_bearing(deg)[0], found.pose.position.y - at_bearing(deg)[1]) < 1e-6


def test_stale_camera_frames_are_not_used():
    s = Script(yard=[at_bearing(0.0)], perceive_settle_s=0.5)
    s.feed(s.m.start(s.t))
    s.finish_motion()
    entered = s.t
    s.feed(s.m.on_logs(logs_msg(entered - 1.0, [at_bearing(0.0)]), entered + 0.1))
    assert s.m.state == "perceive"
    s.feed(s.m.on_logs(logs_msg(entered + 0.6, [at_bearing(0.0)]), entered + 0.7))
    assert s.m.state == "look"   # the next view of the scan


def test_timeouts_retry_then_abort_and_look_again():
    s = Script(yard=[at_bearing(0.0)], max_retries=2)
    s.scan()
    s.cluster()
    assert s.m.state == "render"
    renders_before = len([a for a in s.out if isinstance(a, RenderCommand)])
    for _ in range(3):
        s.advance(s.m.settings.timeouts_s["render"] + 0.5)
    renders = [a for a in s.out if isinstance(a, RenderCommand)]
    assert len(renders) - renders_before == 2        # two retries, fresh request ids
    assert len({r.request_id for r in renders}) == len(renders)
    assert [e.attempt for e in s.events("retry")] == [1, 2]
    (abort,) = s.events("abort")
    assert abort.from_state == "render" and "timeout" in abort.reason
    assert s.m.state == "cluster"                    # nothing was grasped: straight to the next try


def test_an_unreachable_target_is_left_after_one_refusal_and_the_next_pile_taken():
    near, other = at_bearing(0.0, 6.4), at_bearing(40.0, 4.0)
    s = Script(yard=[near, other])
    s.scan()
    s.cluster()
    s.render_and_grasp(x=near[0], y=near[1])
    s.finish_motion("refused", "above-target pose in collision: carried_load-bunk 0.01 m")
    (skip,) = s.events("skip")
    assert "left in the yard" in skip.reason and s.m.state == "cluster"
    assert [l.pose.position.x for l in s.last_map().logs] == [pytest.approx(other[0])]
    assert "grasp refused" in s.last_map().left_reasons[0]
    s.load(other)
    s.looks_until("done")
    assert "1 logs left" in s.m.finish_reason and "grasp refused" in s.m.finish_reason
    assert len([m for m in s.motions() if m.action == "grasp"]) == 2


def test_a_twice_missed_target_is_left_and_never_tried_a_third_time():
    target = at_bearing(0.0)
    s = Script(yard=[target], max_failed_cycles=5)
    s.scan()
    for _ in range(2):
        s.cluster()
        s.lift_and_face(target)
        s.miss()                                   # nothing held
        assert s.m.state == "look"                   # the grasp may have moved it: look again
        s.looks_until("cluster" if _ == 0 else "done")
    assert [e.reason for e in s.events("abort")] == ["grasp missed: no log held (grapple_state)"] * 2
    assert "missed 2 times" in s.m.finish_reason
    assert s.m.finish_reason.startswith("yard done, not clear: 1 log(s) within reach left")
    assert len([m for m in s.motions() if m.action == "grasp"]) == 2
    assert s.m.inventory.grasps_succeeded == 0 and s.m.inventory.grasps_attempted == 2


def test_a_missed_log_seen_again_as_a_new_entry_is_still_tried_only_twice():
    target = at_bearing(0.0)
    s = Script(yard=[target])
    s.scan()
    s.cluster()
    s.lift_and_face(target)
    s.miss()
    s.yard = [(target[0] + 0.7, target[1])]        # seen 0.7 m off: a new map entry
    s.looks_until("cluster")
    s.cluster()
    s.lift_and_face(target)                        # the grasp goes where it failed before
    s.miss()
    s.looks_until("cluster")
    s.cluster()
    s.render_and_grasp(x=target[0], y=target[1])   # a third time there: refused before moving
    assert s.events("skip")[-1].reason.endswith("failed 2 times already: target left")
    s.looks_until("done")                          # the last sweep of the yard
    assert "missed 2 times" in s.m.finish_reason
    assert len([m for m in s.motions() if m.action == "grasp"]) == 2


def test_after_a_miss_the_second_grasp_goes_across_the_mapped_log_middle():
    target = at_bearing(0.0)
    s = Script(yard=[target])
    s.scan()
    off = (target[0] + 0.2, target[1] + 0.1)       # the network's grasp, beside the log's axis
    s.cluster()
    s.lift_and_face(off)
    s.miss()
    s.looks_until("cluster")
    s.cluster()
    s.render_and_grasp(x=off[0], y=off[1])         # the same answer again
    second = s.last_motion().grasp
    assert (second.position.x, second.position.y) == pytest.approx(target, abs=1e-6)
    assert second.position.z == pytest.approx(0.15 + 0.25 / 2)    # on top of the mapped log
    assert second.yaw == 0.0                                       # along the log
    assert "across the mapped log's middle" in s.events("retry")[-1].reason
    s.finish_motion()
    s.finish_motion()
    s.miss()                                     # missed again: the target is done with
    s.looks_until("done")
    assert "missed 2 times" in s.m.finish_reason
    assert len([m for m in s.motions() if m.action == "grasp"]) == 2


def test_a_grasp_the_network_does_not_believe_in_goes_across_the_mapped_log():
    target = at_bearing(0.0)
    s = Script(yard=[target])
    s.scan()
    s.cluster()
    s.render_and_grasp(x=target[0] + 0.4, y=target[1], quality=0.01)
    grasp = s.last_motion().grasp
    assert (grasp.position.x, grasp.position.y) == pytest.approx(target, abs=1e-6)
    assert "grasp quality 0.01 below 0.2" in s.events("retry")[-1].reason


def test_a_target_whose_verification_times_out_twice_is_left_too():
    target, other = at_bearing(0.0), at_bearing(40.0)
    s = Script(yard=[target, other], max_retries=0)
    s.scan()
    for k in range(2):
        s.cluster()
        s.lift_and_face(target)
        s.advance(s.m.settings.timeouts_s["verify"] + 1.0)   # no counting frames
        assert s.events("abort")[-1].reason.startswith("verify: timeout")
        s.looks_until("cluster")
    assert [l.pose.position.x for l in s.last_map().logs] == [pytest.approx(other[0])]
    assert "missed 2 times" in s.last_map().left_reasons[0]


def turning_a_load(target):
    """A script whose grasp at `target` has lifted and whose load is turning to the camera."""
    s = Script(yard=[target])
    s.scan()
    s.cluster()
    s.render_and_grasp(x=target[0], y=target[1])
    s.finish_motion()
    return s


def test_a_slow_turn_to_the_camera_is_waited_for_and_the_counting_frames_timed_from_its_end():
    s = turning_a_load(at_bearing(0.0))
    face = s.last_motion()
    assert face.action == "face"
    limits = s.m.settings.timeouts_s
    s.advance(limits["verify"] + 2.0)                # a half turn takes longer than verify's wait
    assert s.events("timeout") == [] and s.last_motion() is face
    s.finish_motion()                                # faces the camera: frames due from now
    s.advance(limits["verify"] - 1.0)
    assert s.events("timeout") == []
    s.advance(2.0)                                   # still no frame: that is a verify timeout
    assert "no answer within" in s.events("timeout")[-1].reason
    assert s.last_motion().action == "face" and s.last_motion() is not face


def test_a_turn_to_the_camera_that_never_ends_times_out_on_its_own_limit():
    s = turning_a_load(at_bearing(0.0))
    s.advance(s.m.settings.timeouts_s["face"] + 1.0)
    assert "no turn to the camera within" in s.events("timeout")[-1].reason


def test_counting_takes_the_median_of_frames_of_the_load_facing_the_camera():
    target = at_bearing(0.0)
    s = Script(yard=[target], verify_frames=5, second_view_below=0.0)
    s.scan()
    s.aim(target)
    s.finish_motion()                                # lifted; now turning to the camera
    s.count(3)                                       # a frame while it turns: not used
    assert s.m.counts == []
    s.finish_motion()
    s.t -= 0.8
    s.count(3)                                       # before it settled: not used either
    assert s.m.counts == []
    for n in (2, 0, 2, 3, 2):
        assert s.m.state == "verify"
        s.count(n)
    assert s.m.state == "unload" and s.m.held == 2


def test_an_unsure_count_is_taken_again_from_a_second_view_and_both_decide():
    # yard seed 905: one log held, counted 2 at 0.55 (1 at 0.45); a view turned 0.35 rad says 1
    target = at_bearing(0.0)
    s = Script(yard=[target], verify_frames=2)
    s.scan()
    s.aim(target)
    s.finish_motion()                                # lifted
    s.finish_motion()                                # facing the camera
    for _ in range(2):
        s.count(2, probabilities=[0.0, 0.45, 0.55, 0.0, 0.0])
    turn = s.last_motion()
    assert s.m.state == "verify" and turn.action == "face" and turn.yaw == pytest.approx(0.35)
    s.count(2, probabilities=[0.0, 0.0, 1.0, 0.0, 0.0])   # while it turns: not used
    s.finish_motion()
    for _ in range(2):
        s.count(1, probabilities=[0.0, 0.8, 0.2, 0.0, 0.0])
    assert s.m.state == "unload" and s.m.held == 1
    assert any(e.reason.startswith("second view") and e.reason.endswith(": 1 log(s)") for e in s.events("check"))


def test_a_sure_count_takes_no_second_view():
    target = at_bearing(0.0)
    s = Script(yard=[target], verify_frames=2)
    s.scan()
    s.aim(target)
    s.finish_motion()
    s.finish_motion()
    for _ in range(2):
        s.count(2, probabilities=[0.0, 0.01, 0.98, 0.01, 0.0])
    assert s.m.state == "unload" and s.m.held == 2
    assert sum(1 for m in s.motions() if m.action == "face") == 1


def test_the_release_goes_on_to_the_look_pose_of_the_pile_just_grasped():
    target = at_bearing(30.0)
    s = Script(yard=[target])
    s.scan()
    s.load(target)
    release = [m for m in s.motions() if m.action == "release"][-1]
    look = s.last_motion()
    assert look.action == "look" and look.yaw == release.return_slew
    assert s.m.map.coverage.visible(np.array([[*target, 0.0]]), release.return_slew)[0]


@pytest.mark.parametrize("classes, saturates_at, corrected", [(4, 3, True), (5, 3, True), (5, 4, False)])
def test_a_saturated_count_is_corrected_by_the_logs_gone_from_the_pile(classes, saturates_at, corrected):
    # four logs left with the grasp, counted 3: the top class of a 0..3 network ("3 or more"); for
    # a 0..4 one, 3 is read as "3 or more" too (count_saturates_at: yard seed 201, a 4-log load
    # counted 3 at 0.99), unless its counts are trusted up to its top class
    pile = [at_bearing(0.0), at_bearing(4.0, 4.3), at_bearing(-4.0), at_bearing(8.0, 4.7), at_bearing(14.0)]
    s = Script(yard=pile, count_saturates_at=saturates_at)
    s.scan()
    s.load(pile[0], held=3, classes=classes)
    s.yard = pile[4:]
    s.looks_until("cluster")
    (check,) = counting_checks(s)
    assert ("recounted" in check.reason) == corrected
    assert s.m.inventory.logs_loaded == (4 if corrected else 3)


def test_an_unsure_count_is_fused_with_the_logs_gone_from_the_pile():
    # two logs left with the grasp; the network said 3 at 0.55, 2 at 0.4: the map's 2 is likelier
    pile = [at_bearing(0.0), at_bearing(4.0, 4.3), at_bearing(14.0)]
    s = Script(yard=pile, second_view_below=0.0)
    s.scan()
    s.load(pile[0], held=3, probabilities=[0.0, 0.02, 0.40, 0.55, 0.03])
    s.yard = pile[2:]
    s.looks_until("cluster")
    (check,) = counting_checks(s)
    assert "recounted -1" in check.reason and "2 is the likelier load" in check.reason
    assert s.m.inventory.logs_loaded == 2


def test_an_unsure_count_is_not_recounted_by_a_view_that_shows_no_log_gone():
    # yard seed 206: 2 logs held and counted 2 at 0.61, the next view matched the pile's entries
    # to its settled logs and saw none leave; the fusion took 1. No log gone is no evidence.
    pile = [at_bearing(0.0), at_bearing(4.0, 4.3), at_bearing(14.0)]
    s = Script(yard=pile, second_view_below=0.0)
    s.scan()
    s.load(pile[0], held=2, probabilities=[0.0, 0.38, 0.61, 0.01, 0.0])
    s.yard = pile                                    # a log settled where each taken one lay
    s.looks_until("cluster")
    (check,) = counting_checks(s)
    assert check.reason.startswith("not rechecked: counted 2")
    assert s.m.inventory.logs_loaded == 2


def test_fused_count_keeps_a_sure_count_and_reads_the_top_class_as_or_more():
    assert fused_count([0.0, 0.02, 0.40, 0.55, 0.03], 2, 0.75) == 2
    assert fused_count([0.0, 0.02, 0.40, 0.55, 0.03], 3, 0.75) == 3
    assert fused_count([0.02, 0.95, 0.03, 0.0, 0.0], 2, 0.75) == 1   # sure of 1: the map is off
    assert fused_count([0.02, 0.95, 0.03, 0.0, 0.0], 0, 0.75) == 1
    assert fused_count([0.0, 0.0, 0.05, 0.15, 0.80], 6, 0.75) == 4   # "4 or more" fits 6 gone
    assert fused_count([0.0, 0.0, 0.05, 0.45, 0.50], 3, 0.75) == 3
    # a tallied load is never recounted to nothing (yard seed 204: counted 3 of 2, map saw 0 leave)
    assert fused_count([0.20, 0.22, 0.21, 0.33, 0.04], 0, 0.75) == 1
    assert fused_count([0.20, 0.22, 0.21, 0.33, 0.04], 0, 0.75, least=0) == 0
    # the default 0.5: the map's count wins against a network below about 0.7 (yard seed 912: a
    # right 2 at 0.82 lost to the map's 3 at 0.75; seed 213: a wrong 2 at 0.60 mended to the map's 1)
    assert fused_count([0.0, 0.0, 0.82, 0.18, 0.0], 3, 0.75) == 3
    assert fused_count([0.0, 0.0, 0.82, 0.18, 0.0], 3, Settings().map_count_right) == 2
    assert fused_count([0.01, 0.39, 0.60, 0.0, 0.0], 1, Settings().map_count_right) == 1


def test_the_fusion_and_request_id_settings_refuse_bad_values():
    with pytest.raises(ValueError, match="map_count_right"):
        Settings(map_count_right=1.5)
    with pytest.raises(ValueError, match="first_request_id"):
        Settings(first_request_id=-1)
    with pytest.raises(ValueError, match="count_saturates_at must be at least 1, got 0"):
        Settings(count_saturates_at=0)
    with pytest.raises(ValueError, match="second_view_below must be in"):
        Settings(second_view_below=1.5)
    with pytest.raises(ValueError, match="second_view_turn_rad within"):
        Settings(second_view_turn_rad=2.0)


def test_a_restarted_trajectory_service_resumes_the_grasp():
    target = at_bearing(0.0)
    s = Script(yard=[target])
    s.scan()
    s.aim(target)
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
    target = at_bearing(0.0)
    s = Script(yard=[target])
    s.scan()
    s.aim(target)
    s.finish_motion("failed", "descend: joints did not reach the setpoint")
    assert s.m.state == "execute" and s.last_motion().action == "grasp"
    assert len([m for m in s.motions() if m.action == "grasp"]) == 2


def test_a_full_bunk_ends_the_job():
    target = at_bearing(0.0)
    inv = Inventory(cycles=20, grasps_attempted=20, grasps_succeeded=20, logs_loaded=70, cycle_times=[1.0] * 20)
    s = Script(yard=[target])
    s.m = CycleMachine(s.m.settings, inv)
    s.scan()
    s.cluster()
    s.lift_and_face(target)
    s.count(1)
    assert s.m.state == "done" and s.m.finish_reason.startswith("bunk full")


def test_verification_by_re_perception_counts_the_logs_gone_from_the_pile():
    pile = [at_bearing(0.0), at_bearing(4.0, 4.8), at_bearing(-4.0)]
    s = Script(yard=pile, verify_source="perception")
    s.scan()
    s.cluster()
    s.render_and_grasp(x=pile[0][0], y=pile[0][1])
    s.finish_motion()
    s.t += 1.0
    # one log still on the ground, one hanging in the grapple (high), one gone from view
    s.feed(s.m.on_logs(logs_msg(s.t, [(*pile[1], 0.15), (*pile[0], 2.1)]), s.t))
    assert s.m.state == "unload" and s.m.held == 2


def test_pick_mode_maps_one_view_from_home_and_ends_after_the_lift():
    s = Script(mode="pick")
    s.feed(s.m.start(s.t))
    assert s.m.state == "home" and s.last_motion().action == "home"
    s.finish_motion()
    s.t += 1.0
    s.feed(s.m.on_logs(logs_msg(s.t, [(4.0, 0.5)]), s.t))
    assert s.m.state == "cluster"
    s.cluster()
    s.render_and_grasp()
    s.finish_motion()
    assert s.m.state == "done" and s.m.finish_reason.startswith("picked")
    assert [m.action for m in s.motions()] == ["home", "grasp"]
    s.feed(s.m.start(s.t))                  # the next attempt: a fresh scene, a fresh map
    assert s.m.state == "home" and not s.m.map.entries


def test_pick_mode_area_clear_after_empty_views():
    s = Script(mode="pick")
    s.feed(s.m.start(s.t))
    s.finish_motion()
    for _ in range(2):
        s.t += 1.0
        s.feed(s.m.on_logs(logs_msg(s.t, []), s.t))
    assert s.m.state == "done" and "area clear" in s.m.finish_reason


def test_stop_pause_resume():
    target = at_bearing(0.0)
    s = Script(yard=[target])
    s.scan()
    s.aim(target)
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
    target = at_bearing(0.0)
    s = Script(yard=[target])
    s.scan()
    s.cluster()
    s.render_and_grasp(x=float("nan"))
    assert s.m.state == "grasp" and "not finite" in s.events("retry")[-1].reason
    assert len([a for a in s.out if isinstance(a, RenderCommand)]) == 2
    s.render_and_grasp()
    assert s.m.state == "execute"


def test_settings_are_checked():
    with pytest.raises(ValueError, match="timeouts_s lacks"):
        Settings(timeouts_s={"home": 1.0})
    with pytest.raises(ValueError, match=r"min_grasp_quality must be in \[0, 1\], got 1.5"):
        Settings(min_grasp_quality=1.5)
    with pytest.raises(ValueError):
        Settings(max_failed_cycles=0)
    with pytest.raises(ValueError, match="yard_radius_m"):
        Settings(yard_radius_m=(5.0, 3.0))
    with pytest.raises(ValueError, match="balance_slide_min_m must be > 0"):
        Settings(balance_slide_min_m=0.0)
    with pytest.raises(ValueError, match="load_axis_tolerance_rad"):
        Settings(load_axis_tolerance_rad=2.0)
    with pytest.raises(ValueError, match="drop_end_margin_m"):
        Settings(drop_end_margin_m=1.5)
    with pytest.raises(ValueError, match="held_lateral_m"):
        Settings(held_lateral_m=0.0)
    for bad in ({"held_below_m": 0.0}, {"held_above_m": -0.1}, {"held_window_m": 2.0}, {"held_centre_dz_m": 0.0},
                {"held_min_length_share": 1.5}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            Settings(**bad)
    with pytest.raises(ValueError, match="fallen_corridor_m"):
        Settings(fallen_corridor_m=-1.0)
    with pytest.raises(ValueError, match="held_open_min_cm"):
        Settings(held_open_min_cm=-80.0)


def test_inventory_survives_as_given():
    inv = Inventory(cycles=3, grasps_attempted=4, grasps_succeeded=3, logs_loaded=5, cycle_times=[1, 2, 3])
    m = CycleMachine(Settings(), dataclasses.replace(inv))
    assert m.cycle == 3 and m.inventory.logs_loaded == 5


def test_a_log_dropped_unannounced_is_found_by_the_last_sweep():
    a, fell = at_bearing(10.0), at_bearing(-60.0, 5.0)
    s = Script(yard=[a])
    s.scan()
    s.load(a)
    s.yard = [fell]                     # a log lost in the carry, where nothing has changed
    s.looks_until("cluster")            # not "done": the sweep before "area clear" sees it
    (found,) = s.last_map().logs
    assert found.pose.position.x == pytest.approx(fell[0])
    # ground seen empty before the load swung over it: the log fell from the load, counted with it;
    # confirmed when grasped (or seen again), it comes off the inventory and is counted again
    assert list(s.m.fallen_pending) == [found.id] and s.m.inventory.logs_loaded == 1
    s.load(fell)
    (fallen,) = [e for e in s.events("check") if "fell from the load of cycle 1 (grasped again)" in e.reason]
    assert s.m.inventory.logs_loaded == 1


@pytest.mark.parametrize("clearance, fallen", [(None, False), (2.0, True)])
def test_a_log_of_the_pile_pushed_on_the_loads_way_is_not_taken_for_one_fallen_from_it(clearance, fallen):
    # yard seeds 1019 and 1020: a log of the pile grasped, pushed 2.3 and 2.1 m, lay on the way
    # the load swung to the bunk, on ground seen empty; it came off the inventory as fallen
    a = at_bearing(10.0)
    pushed = at_bearing(-21.8)                       # 2.5 m from the grasp, on the arc to the bunk
    s = Script(yard=[a], **({} if clearance is None else {"fallen_pile_clearance_m": clearance}))
    s.scan()
    s.load(a)
    s.yard = [pushed]
    s.looks_until("cluster")
    assert bool(s.m.fallen_pending) == fallen
    s.load(pushed)
    assert s.m.inventory.logs_loaded == (1 if fallen else 2)


def test_a_log_rolled_off_the_pile_just_grasped_is_not_taken_for_one_fallen_from_an_earlier_load():
    # yard seed 900: a log rolled off the pile just grasped onto ground an earlier load from
    # another pile had been carried over; it was taken off the inventory as fallen from that load
    a, b = at_bearing(90.0), at_bearing(-30.0, 5.0)
    rolled = at_bearing(-36.0, 4.4)                  # 0.8 m from b, on the way from a to the bunk,
    # in ground the look again at a after its load does not see
    s = Script(yard=[a, b])
    s.scan()
    s.load(a)
    s.looks_until("cluster")
    s.load(b)
    s.yard = [rolled]
    s.looks_until("cluster")
    assert len(s.last_map().logs) == 1 and not s.m.fallen_pending
    s.load(rolled)
    assert s.m.inventory.logs_loaded == 3 and not [e for e in s.events("check") if "fell" in e.reason]
    # and at a pile beside the bunk (seed 910: 1.2 m off its corner), where a log fallen off the
    # bunk would come off the inventory
    b = desc.BUNK
    beside = (b.centre[0] + 0.5 * b.length + 1.2, b.centre[1] - 0.5 * b.width - 0.7)
    s = Script(yard=[at_bearing(10.0), beside])
    s.scan()
    s.load(at_bearing(10.0))
    s.looks_until("cluster")
    s.load(beside)
    s.yard = [(beside[0] - 0.8, beside[1] + 0.2)]      # a log of the pile, rolled off it
    s.looks_until("cluster")
    assert not s.m.fallen_pending and not [e for e in s.events("check") if "fell" in e.reason]


def test_a_phantom_seen_once_on_the_loads_way_does_not_change_the_inventory():
    a, phantom = at_bearing(10.0), at_bearing(-60.0, 5.0)
    s = Script(yard=[a])
    s.scan()
    s.load(a)
    s.yard = [phantom]
    s.looks_until("cluster")
    assert s.m.fallen_pending
    s.yard = []                                    # not there: the grasps at it miss, and
    for _ in range(2):                             # the views after them find nothing
        s.cluster()
        s.lift_and_face(phantom)
        s.miss()
        s.looks_until("cluster" if s.m.map.targets() else "done")
        if s.m.state == "done":
            break
    assert s.m.inventory.logs_loaded == 1 and not s.m.fallen_pending
    assert not [e for e in s.events("check") if "fell" in e.reason]


def test_a_log_found_away_from_the_loads_way_stays_on_the_inventory():
    a = at_bearing(10.0)
    for found, forget in ((at_bearing(60.0, 5.0), False), (at_bearing(-60.0, 5.0), True)):
        s = Script(yard=[a])
        s.scan()
        if forget:                                   # its ground never seen before the load:
            s.m.map.sectors.point_seen[:] = -np.inf  # a log first seen on the load's way is a find
        s.load(a)
        s.yard = [found]
        s.looks_until("cluster")
        assert len(s.last_map().logs) == 1
        assert s.m.inventory.logs_loaded == 1 and not [e for e in s.events("check") if "fell" in e.reason]


def test_a_log_held_off_its_centre_is_placed_by_its_centre():
    target = at_bearing(0.0)                         # its axis along base x (yaw 0)
    for rotator, way in ((np.pi / 2, 0.0), (-2.5, np.pi)):
        s = Script(yard=[target], balance_grasps=False)
        s.scan()
        s.aim((target[0] + 0.6, target[1]))          # grasped 0.6 m from the log's middle
        s.m.on_slew(0.0, np.pi / 2)                  # the tongs' hinge axis along the log
        s.finish_motion()
        s.m.on_slew(0.0, rotator)                    # after the face: the rotator turned
        s.finish_motion()
        s.count(1)
        unload = s.last_motion()
        assert unload.action == "unload" and abs(unload.yaw - way) % (2 * np.pi) == pytest.approx(0.0, abs=1e-9)
        centre = np.array(unload.point[:2]) + s.m.load_offset * np.array([np.cos(unload.yaw), np.sin(unload.yaw)])
        assert s.m.load_offset == pytest.approx(-0.6, abs=1e-6)
        assert centre == pytest.approx(desc.BUNK.centre, abs=1e-6)
        assert [e for e in s.events("check") if "off its centre" in e.reason]


def test_a_load_is_placed_by_its_logs_as_perception_saw_them_in_the_tongs_not_as_mapped():
    from crane.kinematics import grapple_yaw, plumb_grasp_centre
    target = at_bearing(0.0)                         # its axis along base x (yaw 0)
    joints = {"slew": 0.0, "main_boom": 1.0, "outer_boom": -0.4, "telescope": 0.5, "rotator": np.pi / 2}
    centre, hinge = plumb_grasp_centre(joints), grapple_yaw(joints)
    axis = np.array([np.cos(hinge), np.sin(hinge)])
    at = lambda along, dz=0.0: (*(centre[:2] + along * axis), centre[2] + dz)
    for held, offset in ((1, 0.25), (2, 0.55)):
        s = Script(yard=[target], balance_grasps=False)
        s.scan()
        s.aim((target[0] + 0.6, target[1]))          # mapped: the log's centre 0.6 m behind the grasp
        s.m.on_slew(0.0, np.pi / 2)
        s.finish_motion()                            # lifted
        s.m.on_slew(0.0, np.pi / 2, joints)
        s.finish_motion()                            # faced the camera: frames from now count
        s.t += 1.0                                   # the aimed log 0.25 m ahead of the grasp centre, a
        s.feed(s.m.on_logs(logs_msg(s.t, [at(0.25), at(0.85, -0.6), at(0.0, 0.4)]), s.t))   # second
        s.count(held)                                # caught by its end under it, the tongs' arm over it
        unload = s.last_motion()
        assert unload.action == "unload"
        assert s.m.load_offset == pytest.approx(offset, abs=1e-6), held
        placed = np.array(unload.point[:2]) + offset * np.array([np.cos(unload.yaw), np.sin(unload.yaw)])
        assert placed == pytest.approx(desc.BUNK.centre, abs=1e-6)
        assert [e for e in s.events("check") if "seen" in e.reason and "off its centre" in e.reason]


def test_a_load_of_two_logs_side_by_side_is_centred_between_them_as_far_as_the_aimed_one_allows():
    target = at_bearing(0.0)                         # both axes along base x (yaw 0)
    far = (target[0] - 0.4, target[1] - 1.2)         # another log of the pile, not in the tongs
    # (shift of the partner along the logs, logs held, the load's centre, each log's gap to the bed's middle)
    for shift, held, offset, gaps in ((1.2, 1, 0.0, [0.0]), (0.5, 2, 0.25, [0.25, 0.25]),
                                      (1.2, 2, 0.3, [0.3, 0.9])):   # half a length: the aimed log kept
        partner = (target[0] + shift, target[1] + 0.25)
        s = Script(yard=[target, partner, far], balance_grasps=False)
        s.scan()
        s.aim(target)
        s.m.on_slew(0.0, np.pi / 2)                  # the tongs' hinge axis along the logs
        s.finish_motion()
        s.finish_motion()
        s.count(held)
        unload = s.last_motion()
        assert unload.action == "unload"
        assert abs(s.m.load_offset) == pytest.approx(offset, abs=1e-6), (shift, held)
        ends = [np.array(unload.point[:2]) + o * np.array([np.cos(unload.yaw), np.sin(unload.yaw)])
                for o in s.m.held_offsets[:held]]
        assert [abs(e[0] - desc.BUNK.centre[0]) for e in ends] == pytest.approx(gaps, abs=1e-6), (shift, held)


def test_a_pair_is_looked_at_over_the_bunk_and_moved_along_it_until_its_middle_is_the_beds():
    from crane.kinematics import grapple_yaw, plumb_grasp_centre, solve_grasp_ik
    target = at_bearing(0.0)
    for held, staged_first in ((1, False), (2, True)):
        s = Script(yard=[target], balance_grasps=False)
        s.counted(target, held)
        first = s.last_motion()
        (x, y, z), yaw, planned_middle = s.m.place_drop
        assert first.action == "unload" and (s.m.place == "stage") == staged_first
        assert first.point == pytest.approx((x, y, z + (s.m.settings.place_stage_m if staged_first else 0.0)))
    joints = solve_grasp_ik(first.point, first.yaw, 0.0, directed=True).actuated()
    s.m.on_slew(joints["slew"], joints["rotator"], joints)
    s.finish_motion()                                       # over the bunk: looking, not released
    assert s.m.state == "unload" and s.m.place == "look" and s.last_motion() is first
    centre, hinge = plumb_grasp_centre(joints), grapple_yaw(joints)
    axis = np.array([np.cos(hinge), np.sin(hinge)])
    at = lambda along, dz=0.0: (*(centre[:2] + along * axis), centre[2] + dz)
    loaded = (centre[0] - 0.6 * axis[0], centre[1], z - 0.6)   # in the bunk under the load, not held
    for _ in range(s.m.settings.place_views):   # the pair rides up in the tongs (yard seed 1054: 0.38 m)
        s.t += 0.7
        s.feed(s.m.on_logs(logs_msg(s.t, [at(0.3, 0.38), at(0.7, 0.3), loaded]), s.t))
    lowered = s.last_motion()
    middle = centre[0] + 0.5 * axis[0]                      # halfway between the two held logs
    assert lowered.action == "unload" and lowered.point[1:] == pytest.approx((y, z))
    assert lowered.point[0] == pytest.approx(x + planned_middle - middle, abs=1e-6)
    assert abs(lowered.point[0] - x) > 0.3
    assert [e for e in s.events("check") if "over the bunk (2 of 2 frames" in e.reason and "lowered at x" in e.reason]
    s.finish_motion()
    assert s.m.state == "release" and s.m.dropped_at == pytest.approx((lowered.point[0], y))


def test_a_pair_not_seen_over_the_bunk_is_lowered_where_planned_after_the_look():
    target = at_bearing(0.0)
    s = Script(yard=[target])
    s.counted(target, 2)
    first = s.last_motion()
    s.finish_motion()
    s.advance(s.m.settings.place_look_s)                     # no frame yet: still looking
    assert s.m.place == "look" and s.last_motion() is first
    s.advance(1.0)
    lowered = s.last_motion()
    assert lowered.action == "unload" and lowered.point == pytest.approx(s.m.place_drop[0])
    assert [e for e in s.events("check") if "no held log seen over the bunk (0 of 0 frames)" in e.reason]


def test_a_coordinator_restarted_with_a_counted_load_unloads_and_tallies_it_first():
    target = at_bearing(0.0)
    s = Script(yard=[target])
    s.counted(target, 2)
    assert s.m.state == "unload" and s.m.inventory.held_pending == 2
    kept = dataclasses.replace(s.m.inventory)             # what the state file holds at the kill
    s.m, s.out = CycleMachine(s.m.settings, kept), []
    s.feed(s.m.start(s.t))
    assert s.m.state == "unload" and s.last_motion().action == "unload"
    s.lower()
    assert s.last_motion().action == "release"
    s.finish_motion()
    assert s.m.inventory.logs_loaded == 2 and s.m.inventory.held_pending == 0
    assert s.m.state == "look"                            # then the scan


def test_a_target_missed_twice_across_a_restart_is_not_tried_a_third_time():
    target = at_bearing(0.0)
    s = Script(yard=[target], max_failed_cycles=5)
    s.scan()
    for restart in (False, True):
        if restart:                                   # killed: a new machine from the state file
            kept = state_file.parse_inventory(json.dumps(dataclasses.asdict(s.m.inventory)).encode())
            s.m, s.out = CycleMachine(s.m.settings, kept), []
            s.feed(s.m.start(s.t))
            s.looks_until("cluster")
        s.cluster()
        s.lift_and_face(target)
        s.miss()
        s.looks_until("cluster" if not restart else "done")
    assert "missed 2 times" in s.m.finish_reason


def test_a_coordinator_restarted_during_a_grasp_opens_the_tongs_before_scanning():
    target = at_bearing(0.0)
    s = Script(yard=[target])
    s.scan()
    s.aim(target)                                         # executing: the tongs may close on a log
    assert s.m.inventory.grasping
    s.m, s.out = CycleMachine(s.m.settings, dataclasses.replace(s.m.inventory)), []
    s.feed(s.m.start(s.t))
    assert s.m.state == "release" and s.last_motion().action == "release"
    s.finish_motion()
    assert s.m.state == "look" and s.m.inventory.logs_loaded == 0 and not s.m.inventory.grasping


def test_a_grasp_off_the_log_middle_slides_to_it_unless_another_log_lies_over_it():
    target = at_bearing(0.0)                         # along base x, 2.5 m long
    s = Script(yard=[target])
    s.scan()
    s.cluster()
    s.render_and_grasp(x=target[0] + 0.8, y=target[1], yaw=0.0)
    grasp = s.last_motion().grasp
    assert (grasp.position.x, grasp.position.y) == pytest.approx(target, abs=1e-6)
    assert [e for e in s.events("check") if "slid 0.80 m" in e.reason]
    # a second log lying across the first one's middle, higher: the grasp slides only part way
    cross = (target[0], target[1], 0.4)
    s = Script(yard=[target, cross])
    s.scan()
    s.m.map.entries[2].log.yaw = np.pi / 2
    s.cluster()
    s.render_and_grasp(x=target[0] + 0.8, y=target[1], yaw=0.0)
    grasp = s.last_motion().grasp
    assert target[0] + 0.3 < grasp.position.x < target[0] + 0.8


def test_a_log_off_the_bunk_end_fell_only_where_the_ground_was_seen_empty_before():
    a = at_bearing(10.0)
    off_end = (desc.BUNK.centre[0] + 0.5 * desc.BUNK.length + 0.9, desc.BUNK.centre[1])
    for forget, pending in ((False, 1), (True, 0)):
        s = Script(yard=[a])
        s.scan()
        if forget:      # never seen there: a log lying there from the start, first seen now
            s.m.map.watch_seen[:] = -np.inf
        s.load(a)
        s.yard = [off_end]
        s.looks_until("cluster")
        assert len(s.m.fallen_pending) == pending, forget


# under its bed; and leaning on a bolster, as the plant leaves a log whose centre of mass went past
# one (35 deg, centroid at 0.88 m)
@pytest.mark.parametrize("where, fallen", [
    ((desc.BUNK.centre[0] + 0.3, desc.BUNK.centre[1] + 0.2, 0.1), "under the bunk"),
    ((desc.BUNK.bolster_x[0] - 0.3, desc.BUNK.centre[1] - 0.5, 0.88, -0.6), "leaning on the bunk")])
def test_a_log_fallen_at_the_bunk_is_reported_left_and_comes_off_the_inventory(where, fallen):
    a = at_bearing(10.0)
    s = Script(yard=[a])
    s.scan()
    s.load(a)
    s.yard = [where]
    s.m.looks = [-1.6]                                 # a view of the bunk
    while s.m.state == "look":
        s.look()
    assert s.m.state == "done"
    (left,) = s.last_map().left_reasons
    assert left.startswith(fallen) and s.m.inventory.logs_loaded == 0
    assert s.m.finish_reason.startswith("yard done, not clear")
    assert [e for e in s.events("check") if f"fell from the load of cycle 1 ({fallen}" in e.reason]


def _seen_at_the_bunk_in_the_last_look(stays: bool):
    """A load tallied; then a log under the bunk first seen in the last view of the bunk before
    the job would have finished, and in the later views (`stays`) or never again."""
    under = (desc.BUNK.centre[0] + 0.3, desc.BUNK.centre[1] + 0.2, 0.1)
    a = at_bearing(10.0)
    first_seen = None
    for _ in range(2):
        s = Script(yard=[a])
        s.scan()
        s.load(a)
        s.yard, sees_bunk = [], []
        while s.m.state == "look":
            if len(sees_bunk) == first_seen:
                s.yard = [under]
            elif first_seen is not None and len(sees_bunk) > first_seen and not stays:
                s.yard = []
            s.look()
            sees_bunk.append(bool(s.m.map.coverage.visible(np.array([[*under[:2], 0.0]]), s.m.slew)[0]))
        first_seen = max(i for i, sees in enumerate(sees_bunk) if sees)
    return s


def test_a_log_seen_once_at_the_bunk_is_looked_at_again_before_it_comes_off_the_inventory():
    # yard seeds 210 and 612: a load's log, still settling or seen low past a stake, mapped once
    # under the bunk and taken off the inventory at once; the bunk's truth had it loaded
    phantom = _seen_at_the_bunk_in_the_last_look(stays=False)
    assert [e for e in phantom.events("transition") if "seen once under the bunk: looking again" in e.reason]
    assert phantom.m.state == "done" and phantom.m.inventory.logs_loaded == 1
    assert not [e for e in phantom.events("check") if "fell from" in e.reason]
    assert phantom.m.finish_reason.startswith("area clear")
    real = _seen_at_the_bunk_in_the_last_look(stays=True)
    assert real.m.state == "done" and real.m.inventory.logs_loaded == 0
    assert [e for e in real.events("check") if "(under the bunk, seen again)" in e.reason]
    assert real.m.finish_reason.startswith("yard done, not clear")


def test_looks_refused_again_and_again_end_the_job_instead_of_looping():
    target = at_bearing(30.0)
    s = Script(yard=[target])
    s.scan()
    s.load(target)
    s.m.map.entries.clear()                    # nothing mapped: the stale sectors ask for looks
    for _ in range(5):
        if s.m.state != "look":
            break
        s.finish_motion("refused", "rise before look unreachable")
    assert s.m.state == "done" and s.m.finish_reason.startswith("crane cannot move to look")
    assert len(s.events("skip")) == s.m.settings.max_retries


def test_a_fallen_log_lost_from_view_and_seen_again_is_not_taken_off_twice():
    a, b, fell = at_bearing(10.0), at_bearing(20.0, 5.5), at_bearing(-60.0, 5.0)
    s = Script(yard=[a, b])
    s.scan()
    s.load(a)
    s.yard = [b, fell]
    s.looks_until("cluster")
    assert s.m.fallen_pending
    gone = s.m.fallen_pending.popitem()[0]           # as if never confirmed, then lost from view:
    s.m.map.gone_xy.append(s.m.map.entries.pop(gone).xy.copy())
    s.load(b)                                        # a second load goes the same way
    s.yard = [fell]
    s.looks_until("cluster")                         # the same log, a new entry: not a second fall
    assert not s.m.fallen_pending


def faced_load(verify_frames):
    """A load lifted and turned to the camera, to be counted in `verify_frames` frames."""
    a = at_bearing(5.0)
    s = Script(yard=[a], verify_frames=verify_frames)
    s.scan()
    s.cluster()
    s.lift_and_face(a)
    return s


def counted_nothing(openings):
    """A load lifted and faced, then counted 0 in each frame with these openings (cm)."""
    s = faced_load(len(openings))
    for opening in openings:
        s.count(0, opening=opening)
    return s


def test_a_count_of_nothing_with_the_tongs_held_open_is_taken_as_one_log():
    s = counted_nothing((9.0, 12.0, -65.0))     # the median says open: a thin log the network missed
    assert s.m.state == "unload" and s.m.held == 1
    assert any("tongs stand open" in e.reason for e in s.events("check"))


def test_a_count_of_nothing_is_not_overruled_by_the_opening_after_the_bridge_restarted_in_the_grasp():
    # yard seed 204 under --chaos: the CAN bridge killed in the lift, the tongs empty and open
    s = faced_load(3)
    s.feed(s.m.on_service_back("can_bridge", s.t))
    if s.last_motion().action == "face":           # the step retried: the load turned again
        s.finish_motion()
    for opening in (9.0, 12.0, -65.0):
        s.count(0, opening=opening)
    assert s.m.state == "release" and not any("tongs stand open" in e.reason for e in s.events())


def test_two_views_that_agree_on_nothing_are_not_overruled_by_the_opening():
    # yard seed 1010: the log fell in the first turn; the first view said 1 at 0.80, the second 0
    # at 1.00, and an opening misread at -11 cm took the empty tongs for a load of one
    s = faced_load(2)
    for _ in range(2):
        s.count(1, opening=-11.0, probabilities=[0.2, 0.8, 0.0, 0.0, 0.0])
    assert s.m.state == "verify" and s.last_motion().action == "face"
    s.finish_motion()
    for _ in range(2):
        s.count(0, opening=-11.0, probabilities=[1.0, 0.0, 0.0, 0.0, 0.0])
    assert s.m.state == "release" and not any("tongs stand open" in e.reason for e in s.events())


def test_a_count_of_nothing_with_the_tongs_closed_opens_them_over_the_pile():
    s = counted_nothing((-60.0, 10.0, -70.0))   # one stray frame does not decide
    assert s.m.state == "release" and not any("tongs stand open" in e.reason for e in s.events())


# yard seed 213: a grasp knocked a log out to 7.2 m, and the job said "area clear" over it; 1003: a
# log dropped in a carry from a pile at the end of the slewing range lay past it (slew 1.856 rad
# needed), beyond the area grid, and the same. One lying there from the start is the yard's, not
# the job's: that yard is clear.
@pytest.mark.parametrize("from_the_start", [True, False])
@pytest.mark.parametrize("target, out, why", [(at_bearing(10.0), at_bearing(-40.0, 7.1), "beyond reach"),
                                              (at_bearing(90.0), at_bearing(110.0, 5.1), "out of reach: slew")])
def test_a_log_the_crane_put_out_of_reach_keeps_the_yard_from_being_clear(from_the_start, target, out, why):
    s = Script(yard=[target, out] if from_the_start else [target])
    s.scan()
    s.load(target)
    s.yard = [out]
    s.looks_until("done")
    (left,) = s.m.map.left_report()
    assert why in left
    if from_the_start:
        assert s.m.finish_reason.startswith("area clear") and "dropped or pushed" not in left
    else:
        assert s.m.finish_reason.startswith("yard done, not clear: 1 log(s) moved out of reach by the crane")
        assert "not there before the crane's grasps: dropped or pushed out of reach" in left


@pytest.mark.parametrize("first", [True, False])
def test_a_pile_a_loaded_bunk_would_hide_is_taken_before_the_nearest_one(first):
    # yards 1034, 1035 and 1042: a pile 6 m out behind the bunk, taken after the nearer ones, lay
    # hidden by the bunk's load by then; its grasps went by a stale map and missed twice each
    from services.clustering.clusters import cluster_message
    from services.clustering.settings import Settings as ClusterSettings
    b = desc.BUNK
    behind, near = (b.centre[0] + 0.5, -6.1), (4.0, 0.5)
    s = Script([near, behind], hidden_piles_first=first)
    assert s.m.map.hidden_when_full([behind, near]).tolist() == [True, False]
    assert not s.m.map.hidden_from_every_look(behind)        # the bunk is empty: seen now
    s.scan()
    clusters = cluster_message(s.last_map(), ClusterSettings())
    assert len(clusters.clusters) == 2 and clusters.target_index == 0
    nearest = clusters.clusters[0].centre
    assert np.hypot(nearest.x - near[0], nearest.y - near[1]) < 0.1   # the clustering's target: the near pile
    s.t += 0.2
    s.feed(s.m.on_clusters(clusters, s.t))
    target = [a for a in s.out if isinstance(a, RenderCommand)][-1].cluster.centre
    expected = behind if first else near
    assert np.hypot(target.x - expected[0], target.y - expected[1]) < 0.1
    assert ("a loaded bunk would hide it" in s.events()[-1].reason) == first


@pytest.mark.parametrize("bad", [{"place_views": 0}, {"place_min_logs": -1}, {"place_stage_m": 0.0},
                                 {"place_look_s": 0.0}, {"place_tolerance_m": -0.1}, {"place_above_m": 0.0}])
def test_a_bad_look_over_the_bunk_setting_is_refused_naming_it(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        Settings(**bad)
