"""Scenes as data: the strict loader, Table 4.3 and its randomisation, random piles."""
import json
import math

import numpy as np
import pytest

from crane import description as crane
from sim.scenes import (DATA_DIR, SceneError, load_scene, log_ends, random_scene, scene_from_dict,
                        scene_to_dict, scene_to_json, table43_scene, templates)


def good_doc():
    return {"name": "two", "logs": [
        {"id": 0, "length": 2.6, "diameter": 0.2, "position": [4.0, 0.0, 0.1], "rpy": [0, 0, 0]},
        {"id": 1, "length": 2.6, "diameter": 0.2, "position": [4.0, 0.3, 0.1], "rpy": [0, 0, 0]}],
        "operator_choice": {"log_ids": [0, 1], "grasp": "centre"}}


def test_committed_scene_files_load_and_are_current():
    files = sorted(DATA_DIR.glob("*.json"))
    assert len(files) == 15
    for number in templates():
        path = DATA_DIR / f"table43_{number:02d}.json"
        assert path.read_text() == scene_to_json(table43_scene(number, 0, 0)) + "\n", \
            "run `python -m sim.scenes` and commit sim/scenes/data"
    for path in files:
        assert load_scene(path).logs


@pytest.mark.parametrize("mutate, field", [
    (lambda d: d["logs"][1].pop("diameter"), "logs[1].diameter: missing"),
    (lambda d: d["logs"][0].__setitem__("length", "long"), "logs[0].length: must be a number"),
    (lambda d: d["logs"][0].__setitem__("diameter", -0.2), "logs[0].diameter: must be within"),
    (lambda d: d["logs"][0].__setitem__("position", [1, 2]), "logs[0].position: must be a list"),
    (lambda d: d["logs"][0].__setitem__("colour", "red"), "logs[0].colour: unknown field"),
    (lambda d: d["logs"][1].__setitem__("id", 0), "logs[1].id: duplicate id 0"),
    (lambda d: d["logs"][1].__setitem__("id", True), "logs[1].id: must be an integer"),
    (lambda d: d.__setitem__("name", ""), "name: must not be empty"),
    (lambda d: d["operator_choice"]["log_ids"].append(7), "operator_choice.log_ids[2]: no log"),
    (lambda d: d.__setitem__("log", []), ".log: unknown field"),
])
def test_wrong_scene_names_file_and_field(tmp_path, mutate, field):
    doc = good_doc()
    mutate(doc)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(SceneError) as err:
        load_scene(path)
    assert str(path) in str(err.value) and field in str(err.value)


def test_invalid_json_is_a_scene_error(tmp_path):
    path = tmp_path / "broken.json"
    path.write_text('{"name": "x", "logs": [')
    with pytest.raises(SceneError, match="not valid JSON"):
        load_scene(path)


def test_round_trip_through_dict():
    scene = scene_from_dict(good_doc(), "doc")
    assert scene_from_dict(scene_to_dict(scene), "again") == scene


def test_names_resolve_to_configurations():
    assert load_scene("crossed_pair").name == "table43_03_crossed_pair"
    assert load_scene("table43_07").name.startswith("table43_07")
    with pytest.raises(SceneError, match="unknown Table 4.3 configuration"):
        load_scene("no_such_pile")


@pytest.mark.parametrize("config", range(1, 13))
def test_table43_randomisation(config):
    scenes = [table43_scene(config, attempt, seed=3) for attempt in range(5)]
    dims = {(log.id, log.length, log.diameter) for log in scenes[0].logs}
    for scene in scenes:
        assert {(log.id, log.length, log.diameter) for log in scene.logs} == dims  # same logs
        for log in scene.logs:
            assert 2.5 <= log.length <= 2.8 and 0.1 <= log.diameter <= 0.3
            r = math.hypot(log.position[0] - crane.DH_TABLE[0].a, log.position[1])
            assert 2.6 <= r <= 6.6
        assert set(scene.operator_choice.log_ids) <= {log.id for log in scene.logs}
    centres = [np.mean([log.position[:2] for log in s.logs], axis=0) for s in scenes]
    assert min(np.linalg.norm(centres[0] - c) for c in centres[1:]) > 0.05   # moved about
    assert table43_scene(config, 2, seed=3) == scenes[2]                      # repeatable
    assert table43_scene(config, 2, seed=4) != scenes[2]


def test_positions_cycle_between_attempts():
    # Pyramid of three: the log in the top slot changes from one attempt to the next.
    tops = {max(table43_scene(7, a, 0).logs, key=lambda log: log.position[2]).id for a in range(3)}
    assert tops == {0, 1, 2}


def test_random_scene_piles_are_apart_and_labelled():
    for seed in range(8):
        scene = random_scene(seed, min_gap=1.0)
        piles = {log.pile for log in scene.logs}
        assert 2 <= len(piles) <= 3
        for a in scene.logs:
            for b in scene.logs:
                if a.pile < b.pile:
                    gap = min(np.linalg.norm(p - q) for p in sample(a) for q in sample(b))
                    assert gap - a.diameter / 2 - b.diameter / 2 > 0.9
    assert random_scene(3) == random_scene(3)


def sample(log, n=15):
    ends = log_ends(log)
    return [(1 - t) * ends[0] + t * ends[1] for t in np.linspace(0, 1, n)]


def test_random_scene_refuses_an_impossible_request():
    with pytest.raises(SceneError, match="no room"):
        random_scene(0, piles=(9, 9))
