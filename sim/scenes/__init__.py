"""Scenes as data: Table 4.3 configurations, their randomisation, random multi-pile scenes.

    from sim.scenes import load_scene, table43_scene, random_scene, SceneError
    scene = load_scene("sim/scenes/data/table43_03.json")   # a file ...
    scene = load_scene("crossed_pair")                      # ... or a configuration (attempt 0)
    scene = table43_scene(3, attempt=2, seed=7)
    scene = random_scene(seed=5, piles=(2, 4))
    scene = random_yard(seed=12)                            # a yard of the yard benchmark
"""
from __future__ import annotations

from pathlib import Path

from .generate import random_scene
from .layout import config_number, log_ends, table43_scene, templates
from .model import (LogSpec, OperatorChoice, Scene, SceneError, load_scene_file, scene_from_dict,
                    scene_to_dict, scene_to_json)
from .yard import random_yard, reachable, reachable_logs

DATA_DIR = Path(__file__).with_name("data")


def load_scene(spec: str | Path, seed: int = 0) -> Scene:
    """A scene from a JSON file path, a committed scene name, or a Table 4.3 configuration
    (number or name; attempt 0 with `seed`), or `random:<seed>`."""
    text = str(spec)
    path = Path(text)
    if path.suffix == ".json" or path.exists():
        return load_scene_file(path)
    if (DATA_DIR / f"{text}.json").exists():
        return load_scene_file(DATA_DIR / f"{text}.json")
    if text.startswith("random:"):
        return random_scene(int(text.split(":", 1)[1]))
    return table43_scene(config_number(text), 0, seed)


__all__ = ["LogSpec", "OperatorChoice", "Scene", "SceneError", "load_scene", "load_scene_file",
           "scene_from_dict", "scene_to_dict", "scene_to_json", "table43_scene", "random_scene",
           "templates", "config_number", "log_ends", "DATA_DIR", "random_yard", "reachable",
           "reachable_logs"]
