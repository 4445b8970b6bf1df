"""Where the held logs lie in the tongs, from perception's logs at the count pose (pure)."""
import math

import numpy as np
import pytest

from schemas import codec
from services.coordinator.held_load import load_centre, load_offset_seen, logs_in_tongs

T = codec.msgtype
CENTRE = (3.0, 1.0, 2.2)
HINGE = 0.5     # rad: the tongs' hinge axis in the base frame


def held(along, lateral=0.0, dz=0.0, length=2.6):
    """A Log message `along` the hinge axis from CENTRE, `lateral` across it, `dz` above it."""
    ax, ay = math.cos(HINGE), math.sin(HINGE)
    x = CENTRE[0] + along * ax - lateral * ay
    y = CENTRE[1] + along * ay + lateral * ax
    return T("loader_msgs/msg/Log")(id=0, pose=codec.pose((x, y, CENTRE[2] + dz), (0.0, 0.0, 0.0, 1.0)),
                                    roll=0.0, pitch=0.0, yaw=HINGE, length=length, diameter=0.25,
                                    confidence=0.9, visible_fraction=1.0)


def seen(*logs):
    return logs_in_tongs(list(logs), CENTRE, HINGE, lateral_m=0.45, below_m=1.3, above_m=0.15, centre_dz_m=0.15,
                         min_length_m=2.0)


def test_the_logs_in_the_tongs_are_told_from_the_tongs_arms_the_ground_and_other_logs():
    aimed = held(0.2)
    caught_by_an_end = held(0.9, lateral=0.1, dz=-0.6)       # hangs pitched under the tongs
    arm = held(0.1, lateral=0.42, dz=0.38)                   # a piece of the tongs over the centre
    on_the_ground = held(0.0, dz=-2.0)
    beside = held(0.0, lateral=0.8)                          # a log of the pile beside the load
    past_its_length = held(1.5, length=2.6)                  # its centre 1.5 m off: not through the tongs
    assert seen(arm, beside, caught_by_an_end, on_the_ground, aimed, past_its_length) == pytest.approx([0.2, 0.9])
    # a piece of the log (the tongs hide its middle) has its own centroid: no stand-in for the log's
    assert seen(held(-0.9, length=1.1), caught_by_an_end) == []
    assert seen(held(-0.9, length=1.1), aimed) == pytest.approx([0.2])
    # a frame that misses the log the tongs closed on says nothing (what lies under it is no stand-in)
    assert seen(arm, caught_by_an_end, held(-0.25, lateral=0.05, dz=-0.5)) == []


def test_a_load_is_centred_between_its_extreme_logs_as_far_as_the_log_held_best_allows():
    assert load_centre([0.2], 0.3) == pytest.approx(0.2)
    assert load_centre([0.2, 0.6], 0.3) == pytest.approx(0.4)           # both inside the bolsters
    assert load_centre([0.0, 1.0], 0.3) == pytest.approx(0.3)           # too far apart: the first kept
    assert load_centre([0.0, -1.0, 0.2], 0.3) == pytest.approx(-0.3)


def test_the_load_is_centred_over_the_views_that_saw_it():
    views = [[0.2, 0.9], [0.25, 0.85], [], [0.15, 0.95, -0.3]]   # a frame saw a third thing
    assert load_offset_seen(views, 1, 0.5) == pytest.approx(0.2)       # one log held: the nearest
    assert load_offset_seen(views, 2, 0.5) == pytest.approx(0.55)
    assert load_offset_seen(views, 2, 0.3) == pytest.approx(0.5)       # the first log's median 0.2, + 0.3
    assert load_offset_seen(views, 3, 0.5) == pytest.approx(0.5 * (np.median([0.2, 0.25, -0.3]) + 0.9))
    assert load_offset_seen([[], []], 2, 0.3) is None
    assert load_offset_seen([], 1, 0.3) is None
