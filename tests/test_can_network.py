"""The CANopen network map (schemas/canopen): EDS agreement, scaling, field errors, own-frame filter."""
import math
import random
import tomllib
import uuid

import can
import pytest

from crane.description import ACTUATED_JOINTS, JOINT_LIMITS
from canbus import NetworkMapError, SetpointRangeError, load_network, parse_network
from canbus.bus import CanBusSettings, open_bus
from canbus.network import DEFAULT_MAP
from schemas.canopen import MAP_DIR


def test_map_covers_the_actuated_joints_and_agrees_with_the_eds():
    crane = load_network()
    assert set(crane.joints) == set(ACTUATED_JOINTS)
    assert crane.encoder("telescope").kind == "linear"
    assert all(e.tpdo_cob_id == 0x180 + e.node_id for e in crane.encoders)


@pytest.mark.parametrize("joint", ACTUATED_JOINTS)
def test_position_scaling_round_trips_over_the_joint_range(joint):
    ch = load_network().encoder(joint)
    lo, hi = JOINT_LIMITS[joint]
    resolution = ch.position_step_m if ch.kind == "linear" else 2 * math.pi / ch.steps_per_rev
    rng = random.Random(1)
    for value in [lo, hi] + [rng.uniform(lo, hi) for _ in range(200)]:
        error = ch.position_from_counts(ch.counts_from_position(value)) - value
        if joint == "rotator":
            error = math.remainder(error, 2 * math.pi)  # +pi and -pi are one angle
        assert abs(error) <= resolution / 2 + 1e-12
        assert abs(ch.setpoint_value(ch.setpoint_raw(value)) - value) <= ch.setpoint_unit / 2 + 1e-12


def test_rotary_counts_wrap_within_one_turn_and_speed_saturates():
    ch = load_network().encoder("outer_boom")
    assert 0 <= ch.counts_from_position(-3.0) < ch.steps_per_rev
    assert ch.position_from_counts(ch.steps_per_rev - 1) < 0  # just below zero, not 2 pi
    assert ch.raw_from_velocity(1e6) == 32767
    assert abs(ch.velocity_from_raw(ch.raw_from_velocity(0.5)) - 0.5) < 2 * math.pi / ch.steps_per_rev


def test_setpoint_that_does_not_fit_int16_is_refused():
    with pytest.raises(SetpointRangeError, match="slew"):
        load_network().encoder("slew").setpoint_raw(4.0)


def _doc():
    return tomllib.loads(DEFAULT_MAP.read_text())


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["encoder"][0].__setitem__("tpdo_cob_id", 0x181), "tpdo_cob_id"),
    (lambda d: d["encoder"][1].pop("node_id"), "missing field 'node_id'"),
    (lambda d: d["encoder"][2].__setitem__("steps_per_rev", 4096), "steps_per_rev"),
    (lambda d: d["encoder"][3].__setitem__("position_step_m", 1e-4), "position_step_m"),
    (lambda d: d["encoder"][4].__setitem__("kind", "angular"), "field 'kind'"),
    (lambda d: d["encoder"][4].__setitem__("setpoint_subindex", 1), "setpoint_subindex"),
    (lambda d: d["encoder"][0].__setitem__("eds", "nope.eds"), "field 'eds'"),
    (lambda d: d["plc"].__setitem__("commit_cob_id", 0x321), "commit_cob_id"),
    (lambda d: d["encoder"][0].__setitem__("node_id", "0x11"), "must be int"),
])
def test_wrong_map_is_refused_naming_the_field(edit, message):
    doc = _doc()
    edit(doc)
    with pytest.raises(NetworkMapError, match=message):
        parse_network(doc, MAP_DIR)


def test_own_frames_are_filtered_and_others_arrive():
    settings = CanBusSettings(channel=f"239.74.{random.randint(1, 254)}.{random.randint(1, 254)}",
                              port=40000 + uuid.uuid4().int % 20000)
    a, b = open_bus(settings), open_bus(settings)
    try:
        a.send(can.Message(arbitration_id=0x191, data=[1, 2], is_extended_id=False))
        got = b.recv(2.0)
        assert got is not None and got.arbitration_id == 0x191 and bytes(got.data) == b"\x01\x02"
        assert a.recv(0.2) is None  # its own echo is dropped
        b.send(can.Message(arbitration_id=0x220, data=[3], is_extended_id=False))
        got = a.recv(2.0)
        assert got is not None and got.arbitration_id == 0x220
    finally:
        a.shutdown()
        b.shutdown()
