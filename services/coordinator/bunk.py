"""Where the next load goes in the bunk (pure): planned from what is already there.

The counted inventory says how many logs lie in the bunk; with the logs' diameters that gives
the height of the load so far, laid in layers between the stakes. Each load is dropped over the
bunk with its lowest log clear above that height, alternating across the bed so the layer fills
evenly; a load that would rise above the stakes finds the bunk full.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from crane import description as desc

# Across the bed, from its middle: where successive loads are dropped, m. The tongs open fully
# across the bed, and their tips (opening_max_cm apart) must stay clear of the stakes: at +-0.3 m
# a tip reached 1.03 m out, past a stake's inner face at 0.9 m. (The logs that yard seeds 1018,
# 1023, 1025 and 1027 lifted out with the opened tongs rode out on a tong tip in every lane.)
TIP_CLEARANCE_M = 0.02
_LANE = (0.5 * desc.BUNK.width - desc.BUNK.stake_section - TIP_CLEARANCE_M - 0.5 * desc.GRAPPLE.tong_thickness
         - desc.GRAPPLE.opening_max_cm / 200.0)
LANES = (0.0, -_LANE, _LANE)
# Logs nest into the grooves of the layer under them: a layer adds this share of a diameter.
LAYER_PITCH = 0.87


@dataclass(frozen=True)
class Drop:
    point: tuple[float, float, float]   # grasp centre when the tongs open, base frame
    yaw: float                          # log direction: along the bunk
    fill_height: float                  # load height under it, m above the bed


def fill_height(logs_in_bunk: int, diameter: float) -> float:
    """Height above the bed of `logs_in_bunk` logs of `diameter`, laid in layers."""
    b = desc.BUNK
    per_layer = max(1, int((b.width - 2 * b.stake_section) // diameter))
    layers = math.ceil(logs_in_bunk / per_layer) if logs_in_bunk else 0
    return layers * diameter * LAYER_PITCH


def next_drop(logs_in_bunk: int, loads_so_far: int, diameter: float, load_logs: int,
              clearance: float, fill_diameter: float | None = None) -> Drop | None:
    """Where to drop a load of `load_logs` logs of about `diameter` onto `logs_in_bunk` logs of
    about `fill_diameter` (default: `diameter`); None when the bunk is full."""
    b = desc.BUNK
    height = fill_height(logs_in_bunk, diameter if fill_diameter is None else fill_diameter)
    load_height = diameter * (1 + LAYER_PITCH * (max(load_logs, 1) - 1) / 2)
    if height + load_height > b.stake_height:
        return None
    lane = LANES[loads_so_far % len(LANES)]
    # the held logs hang under the grasp centre by about a diameter
    z = b.bed_height + height + clearance + diameter
    return Drop((b.centre[0], b.centre[1] + lane, z), 0.0, height)
