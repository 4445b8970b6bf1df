"""The pybullet plant in-process: friction grasps, passive swing, scene plausibility, cameras."""
import math

import numpy as np
import pybullet as p
import pytest

from crane.kinematics import solve_grasp_ik
from sim.plant.plant import (BUNK_ID, CRANE_ID, GRAPPLE_CLASS, GRAPPLE_CLOSE, GRAPPLE_OPEN,
                             HELD_LOG_CLASS, Plant)
from sim.plant.settings import CameraSettings, PlantSettings
from sim.scenes import Scene, table43_scene
from sim.scenes.model import LogSpec

CAMERAS = CameraSettings(width=320, height=180)


def grasp_and_lift(plant, point, yaw):
    """The grasp sequence the trajectory service runs: above, open, descend, close, lift."""
    above = solve_grasp_ik(np.add(point, (0, 0, 1.2)), yaw)
    plant.set_grapple(GRAPPLE_OPEN)
    plant.move_joints(above.actuated(), 4.0, 1.0)
    down = solve_grasp_ik(point, yaw, plant.joint_positions()["rotator"])
    plant.move_joints(down.actuated(), 2.5, 0.5)
    plant.set_grapple(GRAPPLE_CLOSE)
    plant.step(int(2.0 * plant.settings.physics_hz))
    plant.move_joints(above.actuated(), 3.0, 1.0)


@pytest.fixture(scope="module")
def single_log_plant():
    plant = Plant(PlantSettings(), CAMERAS, table43_scene(1, 0, 0))
    yield plant
    plant.close()


def test_friction_grasp_lifts_the_log(single_log_plant):
    plant = single_log_plant
    plant.reset(table43_scene(1, 0, 0))
    log = plant.logs()[0]
    grasp_and_lift(plant, log.position, log.rpy[2])
    lifted = plant.logs()[0]
    assert lifted.position[2] > 0.9, "the log is off the ground"
    truth = plant.grapple_truth()
    assert truth.held_ids == [log.id]
    assert -72.8 < truth.opening_cm < 146.2
    # Held by friction: the only constraint in the world is the tongs' synchroniser.
    assert p.getNumConstraints(physicsClientId=plant.client) == 1
    view = plant.render_grapple_camera()
    assert (view.segmentation == GRAPPLE_CLASS).sum() > 50
    assert (view.segmentation == HELD_LOG_CLASS).sum() > 50


def test_a_log_riding_on_the_held_log_is_held_and_one_on_the_ground_is_not():
    """A log on top of a load, touching only the held log, is carried with it: held. Of two logs
    apart, one is lifted and the other put across it (then back on the ground)."""
    scene = Scene("rider", (LogSpec(0, 2.6, 0.24, (4.5, 0.0, 0.122), (0.0, 0.0, 0.3)),
                            LogSpec(1, 2.6, 0.24, (3.0, -3.5, 0.122), (0.0, 0.0, 0.0))), "two logs apart", "test")
    plant = Plant(PlantSettings(), CAMERAS, scene)
    try:
        carried, rider = plant.logs()
        grasp_and_lift(plant, carried.position, carried.rpy[2])
        assert plant.grapple_truth().held_ids == [carried.id]
        carried = plant.logs()[0]
        yaw = carried.rpy[2]   # on top of the carried log, 0.8 m from the tongs along it
        top = carried.position + (0.8 * math.cos(yaw), 0.8 * math.sin(yaw),
                                  0.5 * (carried.diameter + rider.diameter) - 0.003)
        across = p.getQuaternionFromEuler((0.0, 0.5 * math.pi, yaw + 0.5 * math.pi))
        p.resetBasePositionAndOrientation(plant.log_body(rider.id), top.tolist(), across,
                                          physicsClientId=plant.client)
        plant.step(1)
        assert plant.grapple_truth().held_ids == sorted([carried.id, rider.id])
        p.resetBasePositionAndOrientation(plant.log_body(rider.id), (3.0, -3.0, 0.5 * rider.diameter), across,
                                          physicsClientId=plant.client)
        plant.step(1)
        assert plant.grapple_truth().held_ids == [carried.id]
    finally:
        plant.close()


def test_each_log_contact_has_the_pair_friction_of_the_settings():
    from sim.plant.plant import body_frictions
    s = PlantSettings(log_friction=0.6, ground_friction=0.7, tong_friction=1.0, bunk_friction=0.5,
                      rolling_friction=0.024)
    f = body_frictions(s)
    assert f["log"] ** 2 == pytest.approx(0.6)                      # wood on wood
    assert f["log"] * f["ground"] == pytest.approx(0.7)
    assert f["log"] * f["tong"] == pytest.approx(1.0)
    assert f["log"] * f["bunk"] == pytest.approx(0.5)
    assert 2 * f["log_rolling"] * f["log"] == pytest.approx(0.024)  # Bullet: r_a f_b + f_a r_b
    assert f["tong"] * f["ground_for_tongs"] == pytest.approx(1.0 * 0.7 / 0.6)   # by the product rule
    steel_on_gravel = body_frictions(PlantSettings(tong_ground_friction=0.7))
    assert steel_on_gravel["tong"] * steel_on_gravel["ground_for_tongs"] == pytest.approx(0.7)
    with pytest.raises(ValueError, match="tong_ground_friction"):
        PlantSettings(tong_ground_friction=0.0)
    with pytest.raises(ValueError, match="log_friction"):
        PlantSettings(log_friction=0.0)


def test_the_tongs_touch_the_ground_twin_and_the_logs_the_ground(single_log_plant):
    """Tongs pressed down beside a ground log: their contacts with the ground are with its twin
    (steel on gravel), the log's with the ground itself, and neither with the other."""
    plant = single_log_plant
    plant.reset(table43_scene(1, 0, 0))
    log = plant.logs()[0]
    side = np.array([-math.sin(log.rpy[2]), math.cos(log.rpy[2]), 0.0])
    point = log.position + 0.6 * side
    point[2] = 0.0                                 # the open tongs' tips below the ground
    above = solve_grasp_ik(np.add(point, (0, 0, 1.2)), log.rpy[2])
    plant.set_grapple(GRAPPLE_OPEN)
    plant.move_joints(above.actuated(), 4.0, 1.0)
    plant.move_joints(solve_grasp_ik(point, log.rpy[2], plant.joint_positions()["rotator"]).actuated(), 2.5, 0.5)

    def contacts(a, b):
        return len(p.getContactPoints(a, b, physicsClientId=plant.client))
    body = plant.log_body(log.id)
    assert contacts(plant.crane, plant.ground_for_crane) > 0
    assert contacts(plant.crane, plant.ground) == 0
    assert contacts(body, plant.ground) > 0 and contacts(body, plant.ground_for_crane) == 0
    # the twin is not seen: the cameras see the ground (and its texture)
    _, _, objects, _ = plant._render(plant.true_camera_pose(), plant.crane_intrinsics())
    assert (objects == plant.ground).any() and not (objects == plant.ground_for_crane).any()


@pytest.mark.parametrize("slope, slides", [(0.6, False), (0.8, True)])
def test_a_log_slides_on_the_ground_past_the_pair_friction(slope, slides):
    """Gravity tilted along a ground log's axis by `slope` (tan of the angle): with wood on gravel
    0.7 the log stays at 0.6 and slides at 0.8 (read as body values the pair was 0.42)."""
    scene = Scene("one", (LogSpec(0, 2.6, 0.2, (4.0, 1.0, 0.1), (0.0, 0.0, 0.0)),))
    with Plant(PlantSettings(), CameraSettings(crane_rate_hz=0, grapple_rate_hz=0), scene) as plant:
        start = plant.logs()[0].position
        p.setGravity(9.81 * slope / math.hypot(1, slope), 0, -9.81 / math.hypot(1, slope),
                     physicsClientId=plant.client)
        p.changeDynamics(plant.log_body(0), -1, activationState=p.ACTIVATION_STATE_WAKE_UP,
                         physicsClientId=plant.client)
        plant.step(int(2.0 * plant.settings.physics_hz))
        moved = float(np.linalg.norm(plant.logs()[0].position - start))
    assert (moved > 0.2) is slides, moved


def test_missed_grasp_leaves_the_log_on_the_ground(single_log_plant):
    plant = single_log_plant
    plant.reset(table43_scene(1, 0, 0))
    log = plant.logs()[0]
    yaw = log.rpy[2]
    beside = log.position + 1.2 * np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    grasp_and_lift(plant, beside, yaw)
    assert plant.logs()[0].position[2] < log.position[2] + 0.05
    assert plant.grapple_truth().held_ids == []
    assert plant.grapple_truth().opening_cm == pytest.approx(-72.8, abs=1.0)   # closed on nothing


def test_grapple_swings_free_and_settles(single_log_plant):
    plant = single_log_plant
    plant.reset(None)
    plumb = plant.joint_positions()["main_boom"] + plant.joint_positions()["outer_boom"]
    index = plant.joint_index["grapple_pitch"]
    p.resetJointState(plant.crane, index, plumb + 0.3, physicsClientId=plant.client)
    plant.step(int(0.5 * plant.settings.physics_hz))
    assert abs(plant.joint_positions()["grapple_pitch"] - plumb) < 0.3   # it swung back
    plant.step(int(10 * plant.settings.physics_hz))
    assert plant.joint_positions()["grapple_pitch"] == pytest.approx(plumb, abs=0.03)


@pytest.mark.parametrize("config", range(1, 13))
def test_table43_scenes_start_resting_and_settle(single_log_plant, config):
    plant = single_log_plant
    scene = table43_scene(config, 1, 5)
    plant.settings = PlantSettings(settle_s=0.0)
    plant.reset(scene)
    assert plant.min_separation() > -0.003, "logs start interpenetrating"
    plant.step(int(3.0 * plant.settings.physics_hz))
    for log, spec in zip(plant.logs(), sorted(scene.logs, key=lambda s: s.id)):
        assert np.linalg.norm(log.position - np.array(spec.position)) < 0.08, f"log {log.id} moved"
    plant.settings = PlantSettings()


def test_crane_camera_depth_of_ground_matches_geometry(single_log_plant):
    plant = single_log_plant
    plant.reset(table43_scene(1, 0, 0))
    frame = plant.render_crane_camera()
    k, pose = frame.intrinsics, frame.pose
    assert frame.rgb.shape == (180, 320, 3) and frame.depth.dtype == np.float32
    v, u = np.nonzero((frame.segmentation == -1) & np.isfinite(frame.depth))
    assert len(u) > 0.3 * frame.depth.size
    rays = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u, float)], axis=1)
    expected = -pose[2, 3] / (rays @ pose[:3, :3].T)[:, 2]       # planar depth to z = 0
    error = np.abs(frame.depth[v, u] - expected)
    assert np.median(error) < 0.01 and np.percentile(error, 99) < 0.05
    sky = frame.segmentation[0] == -1
    assert sky.sum() > 100 and np.isnan(frame.depth[0][sky]).all(), "the sky gives no return"
    # The log lands where the pinhole model puts it, with its scene id.
    log = plant.logs()[0]
    centre = pose[:3, :3].T @ (log.position - pose[:3, 3])
    col, row = (int(round(k.fx * centre[0] / centre[2] + k.cx)),
                int(round(k.fy * centre[1] / centre[2] + k.cy)))
    assert frame.segmentation[row, col] == log.id
    assert frame.depth[row, col] == pytest.approx(centre[2], abs=log.diameter)
    assert CRANE_ID in frame.segmentation


def test_bunk_is_segmented_when_slewed_towards_it(single_log_plant):
    plant = single_log_plant
    plant.reset(Scene("empty", ()))
    plant.move_joints({"slew": -1.2}, 3.0, 0.5)
    assert BUNK_ID in plant.render_crane_camera().segmentation
