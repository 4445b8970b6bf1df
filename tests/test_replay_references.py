"""The process-replay references checked against what they claim, not only against the service.

`test_process_replay` diffs a service's output with its recorded output: that catches a change,
but a wrong reference would be protected as faithfully as a right one. Here each recorded output
is judged on its own terms, with geometry and definitions the service does not share:
- clustering: the piles partition the frame's logs, complete linkage holds inside each pile and
  no two piles could merge, and the target is the pile nearest the base;
- perception and rendering: along each reported (or rendered) log's axis, the depth image's
  surface lies one radius from the axis, so the log is where the image says it is;
- grasp: each grasp point is the rendered surface at its pixel, on a log (above the ground);
- counting: the counts agree with what the plant's truth says the tongs held (truth.json, cut
  from the same run), on most frames and never by more than one log;
- trajectory: each plan starts where the crane was measured, keeps to Table 4.2 and the joints'
  speed limits, a look ends at the slew it asked for, a grasp over the grasp point and an
  unload with the grasp centre at the drop point (forward kinematics);
- coordinator: its requests count up by one from the case's first id, the grasp it asks for is
  the grasp service's answer, the unload's drop point lies over the bunk's bed, and the
  inventory after the tally is the load its verify event counted;
- can_bridge: after each setpoint the crane (devices that jump to their target) stands at it,
  clamped to Table 4.2 (a clamp fault said so), except while the e-stop holds it or when the
  setpoint jumps too far from the last (a jump fault says so); the e-stop's fault comes and goes
  with it; every input heard the encoders and the bridge on the bus.
"""
from __future__ import annotations

import itertools
import json
import math
import tomllib

import numpy as np
import pytest

from cameras import PinholeCamera
from cameras.frames import rotation_from_quaternion
from crane import description as desc
from crane.kinematics import CraneModel
from runtime.recording import read
from schemas import codec, keys
from tests.procs import ROOT

CASES = ROOT / "recordings"


def messages(case: str):
    """(key name, decoded message) of a case's recording, in recorded order."""
    for m in read(CASES / case):
        key = keys.by_expr(m.topic)
        yield key.name, codec.decode(m.data, key.msgtype)


def centre(log) -> np.ndarray:
    p = log.pose.position
    return np.array([p.x, p.y, p.z])


def axis(log) -> np.ndarray:
    return np.array([math.cos(log.yaw) * math.cos(log.pitch), math.sin(log.yaw) * math.cos(log.pitch),
                     -math.sin(log.pitch)])   # RPY: a positive pitch tips the x axis down


def surface_point(depth, camera: PinholeCamera, i: int, j: int, position, rotation) -> np.ndarray:
    """The base-frame point the depth image sees at pixel (row i, column j)."""
    ray = np.array([(j - camera.cx) / camera.fx, (i - camera.cy) / camera.fy, 1.0])
    return rotation @ (ray * depth[i, j]) + position


def surface_gaps(log, depth, camera: PinholeCamera, position, rotation, along=0.35):
    """Distance from the log's axis, minus its radius, of the depth image's surface seen at points
    along the axis (the middle `along` fraction of its length each side); NaN where no return."""
    points = centre(log) + np.outer(np.linspace(-along, along, 15) * log.length, axis(log))
    optical = (points - position) @ rotation
    uv = camera.project(optical)
    gaps = []
    for (u, v) in uv:
        i, j = int(round(v)), int(round(u))
        if not (0 <= i < camera.height and 0 <= j < camera.width) or not np.isfinite(depth[i, j]):
            gaps.append(np.nan)
            continue
        seen = surface_point(depth, camera, i, j, position, rotation)
        offset = seen - centre(log)
        gaps.append(np.linalg.norm(offset - (offset @ axis(log)) * axis(log)) - log.diameter / 2)
    return np.array(gaps)


def camera_of(info) -> PinholeCamera:
    k = info.k
    return PinholeCamera(info.width, info.height, k[0], k[4], k[2], k[5])


def test_clustering_reference_is_complete_linkage_and_targets_the_nearest_pile():
    threshold = 2.0   # recordings/clustering/config.toml
    frames, answers = [], []
    for name, msg in messages("clustering"):
        (frames if name == "logs" else answers).append((name, msg))
    clusters = [m for n, m in answers if n == "clusters"]
    assert len(clusters) == len(frames) >= 4
    for (_, logs), piles in zip(frames, clusters):
        ids = sorted(log.id for log in logs.logs)
        assert sorted(log.id for pile in piles.clusters for log in pile.logs) == ids   # a partition
        members = [[centre(log) for log in pile.logs] for pile in piles.clusters]
        for pile in members:
            assert all(np.linalg.norm(a - b) < threshold for a, b in itertools.combinations(pile, 2))
        for a, b in itertools.combinations(members, 2):     # merging any two would break the linkage
            assert max(np.linalg.norm(p - q) for p in a for q in b) >= threshold
        if piles.clusters:
            distances = [np.linalg.norm(np.mean(pile, axis=0)) for pile in members]
            assert piles.target_index == 0 and distances[0] == min(distances)
        else:
            assert piles.target_index == -1


def test_perception_reference_logs_lie_on_the_recorded_depth():
    crane = CraneModel()
    joints, checked = None, 0
    frame = None
    for name, msg in messages("perception"):
        if name == "joint_states":
            joints = dict(zip(msg.name, msg.position))
        elif name == "crane_camera":
            frame = msg
        elif name == "logs":
            pose = crane.camera_pose({"slew": joints["slew"]})
            depth = codec.array_from_image(frame.depth)
            for log in msg.logs:
                gaps = surface_gaps(log, depth, camera_of(frame.info), pose[:3, 3], pose[:3, :3])
                seen = gaps[np.isfinite(gaps)]
                assert len(seen) >= 8, gaps
                # the surface one radius from the axis, to within the camera's noise and the fit's
                assert abs(np.median(seen)) < max(0.03, 0.25 * log.diameter), (log.id, gaps)
                checked += 1
    assert checked >= 6


def test_rendering_reference_depth_shows_the_target_logs():
    cluster, checked = None, 0
    for name, msg in messages("rendering"):
        if name == "target_cluster":
            cluster = msg
        elif name == "render_request":
            cluster = msg.cluster
        elif name == "virtual_depth":
            assert (msg.depth.width, msg.depth.height) == (300, 300)
            assert msg.cluster_id == cluster.id
            q = msg.camera_pose.orientation
            rotation = rotation_from_quaternion(q.x, q.y, q.z, q.w)
            p = msg.camera_pose.position
            depth = codec.array_from_image(msg.depth)
            for log in cluster.logs:
                gaps = surface_gaps(log, depth, camera_of(msg.info), np.array([p.x, p.y, p.z]), rotation,
                                    along=0.2)   # the rendering shortens each log by the grapple's width
                seen = gaps[np.isfinite(gaps)]
                # a log under another shows the upper one's surface: most samples see this one
                assert np.mean(np.abs(seen) < 0.02) >= 0.5 or log_is_covered(log, cluster), (log.id, gaps)
                checked += 1
    assert checked >= 10


def log_is_covered(log, cluster) -> bool:
    """Another log of the pile lies above this one's middle (its surface is not this log's)."""
    here = centre(log)
    return any(other.id != log.id and centre(other)[2] > here[2] + 0.05
               and np.linalg.norm(centre(other)[:2] - here[:2]) < 0.5 * (log.length + other.length) / 2
               for other in cluster.logs)


def test_echo_reference_answers_each_command():
    commands = [m for n, m in messages("echo") if n == "cycle_command"]
    events = [m for n, m in messages("echo") if n == "cycle_events"]
    assert len(events) >= 4 and len(commands) >= len(events)
    for event in events:
        assert event.to_state.startswith("echo:")


def test_grasp_reference_points_lie_on_the_rendered_logs():
    depth_msg, checked = None, 0
    for name, msg in messages("grasp"):
        if name == "virtual_depth":
            depth_msg = msg
        elif name == "grasp":
            camera, depth = camera_of(depth_msg.info), codec.array_from_image(depth_msg.depth)
            i, j = int(round(msg.image_y)), int(round(msg.image_x))
            assert 0 <= i < camera.height and 0 <= j < camera.width and np.isfinite(depth[i, j])
            q, p = depth_msg.camera_pose.orientation, depth_msg.camera_pose.position
            seen = surface_point(depth, camera, i, j, np.array([p.x, p.y, p.z]),
                                 rotation_from_quaternion(q.x, q.y, q.z, q.w))
            grasp = np.array([msg.position.x, msg.position.y, msg.position.z])
            assert np.linalg.norm(seen - grasp) < 0.03, (seen, grasp)
            assert seen[2] > 0.05            # a log's surface, not the ground
            assert 0.0 <= msg.quality <= 1.0
            checked += 1
    assert checked >= 4


def test_counting_reference_agrees_with_what_the_tongs_held():
    truth = {t["publish_time"]: t["held_truth"] for t in json.loads((CASES / "counting" / "truth.json").read_text())}
    frames = [m for m in read(CASES / "counting") if m.topic == keys.lookup("grapple_camera").expr]
    counts = [msg.log_count for name, msg in messages("counting") if name == "grapple_state"]
    assert len(counts) == len(frames) >= 10
    held = [truth[f.publish_time] for f in frames]
    assert {0, 1, 2} <= set(held)
    assert sum(c == h for c, h in zip(counts, held)) >= 0.75 * len(held), list(zip(held, counts))
    assert all(abs(c - h) <= 1 for c, h in zip(counts, held))


def test_trajectory_reference_plans_start_at_the_crane_and_reach_what_was_asked():
    crane = CraneModel()
    joints, request, checked = None, None, 0
    names = list(desc.ACTUATED_JOINTS)
    for name, msg in messages("trajectory"):
        if name == "joint_states":
            joints = dict(zip(msg.name, msg.position))
        elif name == "motion_request":
            request = msg
        elif name == "planned_trajectory":
            assert list(msg.joint_names) == names
            first, last = np.array(msg.points[0].positions), np.array(msg.points[-1].positions)
            np.testing.assert_allclose(first, [joints[j] for j in names], atol=1e-3)
            times = [p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec for p in msg.points]
            assert all(b >= a for a, b in zip(times[:-1], times[1:])) and times[-1] > times[0]
            for p in msg.points:
                for j, q, v in zip(names, p.positions, p.velocities):
                    lo, hi = desc.JOINT_LIMITS[j]
                    assert lo - 1e-6 <= q <= hi + 1e-6 and abs(v) <= desc.MAX_VELOCITY[j] + 1e-6, (j, q, v)
            g = request.grasp.position
            if request.action == "look":
                assert last[0] == pytest.approx(request.grasp.yaw, abs=1e-3)
            elif request.action == "unload":
                centre = crane.grapple_centre(dict(zip(names, last)))
                np.testing.assert_allclose(centre, (g.x, g.y, g.z), atol=0.03)
            elif request.action == "grasp":   # it ends lifted straight above the grasp point
                centre = crane.grapple_centre(dict(zip(names, last)))
                np.testing.assert_allclose(centre[:2], (g.x, g.y), atol=0.06)
                assert centre[2] > g.z + 0.5
            checked += 1
    assert checked == 5


def test_coordinator_reference_asks_in_order_for_what_its_inputs_said():
    first = tomllib.loads((CASES / "coordinator" / "config.toml").read_text())["coordinator"]["first_request_id"]
    b = desc.BUNK
    ids, grasps, held, loaded = [], [], None, None
    for name, msg in messages("coordinator"):
        if name in ("motion_request", "render_request"):
            ids.append(msg.request_id)
        if name == "grasp":
            grasps.append(msg)
        elif name == "motion_request" and msg.action == "grasp":
            asked = grasps[-1].position
            assert (msg.grasp.position.x, msg.grasp.position.y, msg.grasp.position.z) == \
                pytest.approx((asked.x, asked.y, asked.z), abs=1e-6)
        elif name == "motion_request" and msg.action == "unload":
            p = msg.grasp.position
            assert abs(p.x - b.centre[0]) <= 0.5 * b.length and abs(p.y - b.centre[1]) <= 0.5 * b.width - b.stake_section
            assert p.z > b.bed_height
        elif name == "cycle_events" and msg.from_state == "verify" and msg.to_state == "unload":
            held = int(msg.reason.split(" log(s) held")[0])
        elif name == "inventory" and msg.cycles == 1:
            loaded = msg.logs_loaded
    assert ids == list(range(first, first + len(ids))) and len(ids) >= 8
    assert held is not None and loaded == held


def test_can_bridge_reference_follows_its_setpoints_within_table_42_and_holds_on_the_estop():
    inputs, windows = [], []
    for name, msg in messages("can_bridge"):
        if name in ("joint_setpoints", "grapple_command", "estop"):
            inputs.append((name, msg))
            windows.append({"joint_states": None, "faults": []})
        elif name == "joint_states":
            windows[-1]["joint_states"] = msg
        elif name == "crane_faults":
            windows[-1]["faults"].append(msg)
    from services.can_bridge.settings import Settings as BridgeSettings
    jump_limit = BridgeSettings().max_setpoint_jump
    assert len(inputs) == 14
    held, standing, commanded, seen = False, None, None, set()
    for (name, msg), window in zip(inputs, windows):
        codes = {f.code for f in window["faults"] if f.active}
        if name == "estop":
            held = msg.engaged
            assert any(f.code == "estop" and f.active == msg.engaged for f in window["faults"]), window["faults"]
            seen.add("estop")
        state = window["joint_states"]
        assert state is not None
        at = dict(zip(state.name, state.position))
        want = ({j: desc.clamp_to_limits(j, float(v)) for j, v in zip(msg.name, msg.position)}
                if name == "joint_setpoints" else None)
        jumps = want is not None and commanded is not None and max(abs(want[j] - commanded[j]) for j in want) > jump_limit
        if want is not None and not held and not jumps:
            for j, v in want.items():
                assert at[j] == pytest.approx(v, abs=2e-3), (j, at[j], v)
            if any(abs(want[j] - float(v)) > 1e-6 for j, v in zip(msg.name, msg.position)):
                assert "setpoint_clamped" in codes
                seen.add("clamped")
            standing, commanded = at, want
        else:   # the tongs, the e-stop, a setpoint while it holds or one that jumps: the crane stays
            if jumps:
                assert "setpoint_jump" in codes
                seen.add("jump")
            for j, v in (standing or {}).items():
                assert at[j] == pytest.approx(v, abs=2e-3), (name, j)
    assert seen == {"estop", "clamped", "jump"}
    frames = json.loads((CASES / "can_bridge" / "can_frames.json").read_text())
    assert len(frames) == len(inputs) and all(len(w) >= 6 for w in frames)   # 5 encoders and the bridge


JUDGED = ["clustering", "perception", "rendering", "echo", "grasp", "counting", "trajectory", "coordinator",
          "can_bridge"]


@pytest.mark.parametrize("case", JUDGED)
def test_every_reference_case_is_judged_here(case):
    assert (CASES / case / "case.toml").exists()
    assert {p.parent.name for p in CASES.glob("*/case.toml")} <= set(JUDGED), \
        "a new replay case needs its reference judged in this file"


def test_the_depth_check_catches_a_log_half_a_metre_off():
    crane = CraneModel()
    joints = frame = None
    for name, msg in messages("perception"):
        if name == "joint_states":
            joints = dict(zip(msg.name, msg.position))
        elif name == "crane_camera":
            frame = msg
        elif name == "logs" and msg.logs:
            log = msg.logs[0]
            break
    pose = crane.camera_pose({"slew": joints["slew"]})
    depth = codec.array_from_image(frame.depth)
    args = (depth, camera_of(frame.info), pose[:3, 3], pose[:3, :3])
    assert abs(np.nanmedian(surface_gaps(log, *args))) < 0.04
    side = np.array([-math.sin(log.yaw), math.cos(log.yaw), 0.0]) * 0.5
    log.pose.position.x += side[0]
    log.pose.position.y += side[1]
    assert abs(np.nanmedian(surface_gaps(log, *args))) > 0.1
