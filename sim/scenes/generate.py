"""Random scenes: several piles apart (for clustering, datasets, whole-cycle runs)."""
from __future__ import annotations

import math

import numpy as np

from crane import description as crane

from .layout import (DIAMETER_RANGE, LENGTH_RANGE, clear_of_bunk, lay_out, pile_extent, place,
                     templates, within_reach)
from .model import Scene, SceneError


def random_scene(seed: int, piles: tuple[int, int] = (2, 3), min_gap: float = 1.0,
                 radius: tuple[float, float] = (2.6, 6.6),
                 bearing: tuple[float, float] = (-0.85, 0.85),
                 configs: tuple[int, ...] | None = None, reachable: bool = True) -> Scene:
    """A scene of `piles` (inclusive range) piles, each a random Table 4.3 layout with fresh
    log dimensions, at least `min_gap` metres apart (edge to edge) and clear of the bunk.

    With reachable=True every log end lies where the crane can grasp it. Each log's `pile`
    field names its pile, the clustering truth.
    """
    rng = np.random.default_rng([seed, 43])
    count = int(rng.integers(piles[0], piles[1] + 1))
    for _ in range(200):    # a crowded draw is redrawn whole rather than squeezed
        logs = _try_piles(rng, count, min_gap, radius, bearing, configs, reachable)
        if logs is not None:
            break
    else:
        raise SceneError(f"random scene seed {seed}: no room for {count} piles {min_gap} m apart; "
                         f"ask for fewer piles or a wider area")
    return Scene(f"random_{seed}", tuple(logs), f"{count} random piles at least {min_gap} m apart",
                 f"random_scene seed {seed}")


def _try_piles(rng, count, min_gap, radius, bearing, configs, reachable):
    table = templates()
    choices = configs or tuple(table)
    placed: list[tuple[float, float, float]] = []   # x, y, extent
    logs = []
    for pile_index in range(count):
        template = table[int(rng.choice(choices))]
        n = len(template.slots)
        dims = list(zip(rng.uniform(*LENGTH_RANGE, n), rng.uniform(*DIAMETER_RANGE, n)))
        layout = lay_out(template, dims)
        extent = pile_extent(layout)
        for _ in range(200):
            r = rng.uniform(*radius)
            b = rng.uniform(*bearing)
            x, y = crane.DH_TABLE[0].a + r * math.cos(b), r * math.sin(b)
            if any(math.hypot(x - px, y - py) < extent + pe + min_gap for px, py, pe in placed):
                continue
            candidate = place(layout, x, y, rng.uniform(-math.pi, math.pi),
                              list(range(len(logs), len(logs) + n)), pile_index)
            if clear_of_bunk(candidate) and (not reachable or within_reach(candidate, radius)):
                break
        else:
            return None
        placed.append((x, y, extent))
        logs.extend(candidate)
    return logs
