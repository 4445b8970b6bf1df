"""sim.replay_grasps: the trajectory planner and executor driving the plant in-process."""
import math

import pytest

from services.coordinator.settings import Settings as CoordinatorSettings
from services.trajectory.motions import MotionPlanner
from services.trajectory.settings import Settings
from sim.plant.plant import Plant
from sim.plant.settings import CameraSettings, PlantSettings
from sim.replay_grasps import main, replay
from sim.scenes import table43_scene


@pytest.mark.slow
def test_a_grasp_on_the_single_log_lifts_it_and_one_beside_it_does_not():
    log = table43_scene(1, 0, 0).logs[0]
    x, y, z = log.position
    on_log = (x, y, z + log.diameter / 2, log.rpy[2])
    planner = MotionPlanner(Settings())
    with Plant(PlantSettings(seed=0), CameraSettings(crane_rate_hz=0, grapple_rate_hz=0)) as plant:
        assert replay(plant, planner, 1, 0, on_log) == {"lift": 1}
        yaw = log.rpy[2]   # 1 m to the side of the log
        beside = (x - math.sin(yaw), y + math.cos(yaw), on_log[2], yaw)
        assert replay(plant, planner, 1, 0, beside) == {"lift": 0}


@pytest.mark.slow
def test_an_unloaded_single_log_ends_in_the_bunk():
    log = table43_scene(1, 0, 0).logs[0]
    x, y, z = log.position
    planner = MotionPlanner(Settings())
    # opened as the coordinator opens it, its lowest log bunk_drop_clearance_m over the bed (replay's
    # 0.85 m default is older: from there this log, lowered by the shaped lower, rode out in the tongs)
    clearance = CoordinatorSettings().bunk_drop_clearance_m
    with Plant(PlantSettings(seed=0), CameraSettings(crane_rate_hz=0, grapple_rate_hz=0)) as plant:
        counts = replay(plant, planner, 1, 0, (x, y, z + log.diameter / 2, log.rpy[2]), unload=True,
                        drop_clearance=clearance)
    assert counts == {"lift": 1, "face": 1, "transfer": 1, "bunk": 1}


def test_only_trajectory_coordinator_and_plant_settings_can_be_set(tmp_path):
    (tmp_path / "t.json").write_text('{"attempts": []}')
    with pytest.raises(SystemExit, match="not trajectory, coordinator or plant settings"):
        main([str(tmp_path / "t.json"), "--set", "plant.no_such_setting=2"])
    with pytest.raises(SystemExit, match="not trajectory, coordinator or plant settings"):
        main([str(tmp_path / "t.json"), "--set", "perception.min_height=0.1"])


@pytest.mark.parametrize("text", ['{"rows": []}', '{"attempts": [{"config": 1}]}', "not json"])
def test_a_file_that_is_not_a_table44_result_is_refused(tmp_path, text):
    (tmp_path / "t.json").write_text(text)
    with pytest.raises(SystemExit, match="not a table44.json"):
        main([str(tmp_path / "t.json")])
