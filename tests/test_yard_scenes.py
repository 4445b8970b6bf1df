"""Yard scenes (issue 12): 2-4 piles over the whole slewing range, some logs just out of reach,
every log starting at rest in the plant."""
import math

import numpy as np
import pybullet as p
import pytest

from crane import description as crane
from sim.plant.plant import Plant
from sim.plant.settings import CameraSettings, PlantSettings
from sim.scenes import random_yard, reachable, reachable_logs
from sim.scenes.layout import clear_of_bunk
from sim.scenes.yard import SLEW_AXIS_X
from sim.deployment import lowest_z

SEEDS = range(50)


@pytest.fixture(scope="module")
def yards(once_per_run):
    return once_per_run("yards", lambda: {seed: random_yard(seed) for seed in SEEDS})


@pytest.fixture(scope="module")
def plant():
    plant = Plant(PlantSettings(settle_s=0.0), CameraSettings(width=64, height=36))
    yield plant
    plant.close()


def polar(position) -> tuple[float, float]:
    """(radius, bearing) about the slew axis."""
    dx, dy = position[0] - SLEW_AXIS_X, position[1]
    return math.hypot(dx, dy), math.atan2(dy, dx)


def piles_of(yard) -> dict[int, list]:
    piles = {}
    for log in yard.logs:
        piles.setdefault(log.pile, []).append(log)
    return piles


def test_yards_hold_2_to_4_piles_and_8_to_20_logs(yards):
    for seed, yard in yards.items():
        assert yard.name == f"yard_{seed}"
        assert 8 <= len(yard.logs) <= 20, seed
        assert [log.id for log in yard.logs] == list(range(len(yard.logs)))
        in_reach = [pile for pile, logs in piles_of(yard).items() if len(logs) > 1
                    or polar(logs[0].position)[0] < 7.0]
        assert 2 <= len(in_reach) <= 4, seed
        assert clear_of_bunk(list(yard.logs)), seed


def test_piles_spread_over_the_whole_slew_range(yards):
    lo, hi = crane.JOINT_LIMITS["slew"]
    bearings = []
    for yard in yards.values():
        for logs in piles_of(yard).values():
            bearings.append(polar(np.mean([log.position for log in logs], axis=0))[1])
        for log in yard.logs:
            assert lo + 0.1 <= polar(log.position)[1] <= hi - 0.1
    # Beside and behind the home camera view on both sides, every sixth of the range used.
    assert sum(b < -0.9 for b in bearings) >= 10 and sum(b > 0.9 for b in bearings) >= 10
    sectors = np.histogram(bearings, bins=6, range=(lo + 0.1, hi - 0.1))[0]
    assert sectors.min() >= 5, sectors


def test_pile_logs_are_reachable_and_about_half_the_yards_have_logs_out_of_reach(yards):
    yards_with_out_of_reach = 0
    for seed, yard in yards.items():
        flags = reachable_logs(yard.logs)
        piles = piles_of(yard)
        out = [log for log, ok in zip(yard.logs, flags) if not ok]
        assert len(out) <= 2, seed
        for log in out:
            assert 7.0 <= polar(log.position)[0] <= 8.0, seed
            assert len(piles[log.pile]) == 1, "an out-of-reach log is a pile of its own"
        for log, ok in zip(yard.logs, flags):
            assert ok or log in out
            if polar(log.position)[0] <= 6.6:
                assert ok, f"yard {seed} log {log.id} in a pile but unreachable"
        yards_with_out_of_reach += bool(out)
    assert 15 <= yards_with_out_of_reach <= 35


def test_reachable_follows_the_grasp_ik():
    assert reachable((SLEW_AXIS_X + 5.0, 0.0, 0.15), 0.3)
    assert reachable((SLEW_AXIS_X, 4.0, 0.6), 1.0)           # beside the crane, on a heap
    assert not reachable((SLEW_AXIS_X + 7.5, 0.0, 0.15), 0.0)   # beyond the boom's reach
    assert not reachable((SLEW_AXIS_X - 4.0, 0.0, 0.15), 0.0)   # behind: outside the slew range


def test_the_same_seed_gives_the_same_yard(yards):
    assert random_yard(7) == yards[7]
    assert random_yard(8) != yards[7]


def test_no_log_starts_interpenetrating_a_log_the_ground_or_the_crane(yards, plant):
    for seed, yard in yards.items():
        plant.load_logs(yard)
        assert plant.min_separation() > -0.003, f"yard {seed}: logs start interpenetrating"
        for log in yard.logs:
            assert not p.getClosestPoints(plant.crane, plant.log_body(log.id), 0.0,
                                          physicsClientId=plant.client), f"yard {seed}"


@pytest.mark.parametrize("seed", [1, 7, 12])
def test_yards_settle_in_the_plant(plant, seed):
    yard = random_yard(seed)
    plant.reset(yard)       # settle_s = 0: the logs as laid out
    start = {log.id: log.position.copy() for log in plant.logs()}
    plant.step(int(3.0 * plant.settings.physics_hz))
    for log in plant.logs():
        assert np.linalg.norm(log.position - start[log.id]) < 0.5, f"log {log.id} moved"
        axis = log.rotation[:, 0]
        lowest = lowest_z(log.position[2], axis[2], log.length, log.diameter)
        assert lowest > -0.01, f"log {log.id} below the ground"
