import dataclasses
import time

import numpy as np
import pytest
import zenoh
from hypothesis import given, settings, strategies as st

from runtime import config as cfg
from schemas import codec, keys
from tests import procs


def command(text, cycle=1):
    return codec.msgtype("loader_msgs/msg/CycleCommand")(header=codec.header(0.0), command=text, cycle=cycle)


@dataclasses.dataclass(frozen=True)
class Inner:
    gain: float = 1.0


@dataclasses.dataclass(frozen=True)
class Example:
    rate_hz: float = 10.0
    count: int = 3
    name: str = "x"
    inner: Inner = Inner()
    joints: list[str] = dataclasses.field(default_factory=list)


def test_config_defaults_and_values():
    got = cfg.section({"svc": {"rate_hz": 5, "inner": {"gain": 2}}}, "svc", Example, "f.toml")
    assert got.rate_hz == 5.0 and got.inner.gain == 2.0 and got.count == 3


@pytest.mark.parametrize("values, fragment", [
    ({"rate": 5}, "unknown setting 'rate'"),
    ({"count": 2.5}, "count: expected an integer"),
    ({"name": 3}, "name: expected a string"),
    ({"inner": {"gian": 1}}, "unknown setting 'gian'"),
    ({"joints": "slew"}, "joints: expected a list"),
])
def test_config_refuses_bad_settings_with_their_name(values, fragment):
    with pytest.raises(cfg.ConfigError, match="f.toml") as err:
        cfg.section({"svc": values}, "svc", Example, "f.toml")
    assert fragment in str(err.value)


def test_bad_config_file_is_refused_with_its_path(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[zenoh\nmode = 1")
    with pytest.raises(cfg.ConfigError, match="bad.toml: not valid TOML"):
        cfg.load_file(bad)
    with pytest.raises(cfg.ConfigError, match="not found"):
        cfg.load_file(tmp_path / "missing.toml")


def test_shipped_config_shared_sections_are_valid():
    doc = cfg.load_file()
    cfg.zenoh_settings(doc, "sim.toml")
    cfg.section(doc, "clock", cfg.ClockSettings, "sim.toml")
    cfg.section(doc, "logging", cfg.LoggingSettings, "sim.toml")


def test_key_table_is_consistent():
    exprs = [k.expr for k in keys.KEYS.values()]
    assert len(exprs) == len(set(exprs))
    for key in keys.KEYS.values():
        assert key.expr.startswith("loader/"), key
        if key.kind != "liveliness":
            codec.typestore().types[key.msgtype]  # every type is known
    with pytest.raises(keys.UnknownKeyError):
        keys.lookup("no_such_key")
    assert keys.by_expr("loader/health/perception").name == "health"


NUMPY_BASE = {"float32": np.float32, "float64": np.float64, "int8": np.int8, "uint8": np.uint8,
              "int16": np.int16, "uint16": np.uint16, "int32": np.int32, "uint32": np.uint32,
              "int64": np.int64, "uint64": np.uint64}


def sample_message(name: str, k: int = 1):
    """An instance of `name` with every field set to a value that depends on `k` and the field,
    sequences two long (numeric ones as numpy arrays, as the codec decodes them)."""
    from rosbags.typesys.store import Nodetype
    ts = codec.typestore()

    def value(node, i):
        kind, spec = node
        if kind == Nodetype.NAME:
            return sample_message(spec, k + i)
        if kind == Nodetype.BASE:
            base = spec[0]
            if base == "string":
                return f"s{k}-{i}"
            if base == "bool":
                return (k + i) % 2 == 0
            return NUMPY_BASE[base](k + i) if base in NUMPY_BASE else k + i
        inner, length = spec
        n = length or 2
        if inner[0] == Nodetype.BASE and inner[1][0] in NUMPY_BASE:
            return np.arange(k + i, k + i + n).astype(NUMPY_BASE[inner[1][0]])
        if inner[0] == Nodetype.BASE and inner[1][0] == "bool":
            return np.arange(k + i, k + i + n) % 2 == 0
        return [value(inner, i + j) for j in range(n)]

    _, fields = ts.fielddefs[name]
    return codec.msgtype(name)(**{f: value(node, i) for i, (f, node) in enumerate(fields)})


def equal(a, b) -> bool:
    if hasattr(a, "__dataclass_fields__"):
        return type(a) is type(b) and all(equal(getattr(a, f), getattr(b, f)) for f in a.__dataclass_fields__)
    if isinstance(a, np.ndarray):
        return a.dtype == np.asarray(b).dtype and np.array_equal(a, b)
    if isinstance(a, list):
        return len(a) == len(b) and all(equal(x, y) for x, y in zip(a, b))
    return a == b


def test_every_message_type_round_trips():
    names = sorted(n for n in codec.typestore().types if n.startswith("loader_msgs/"))
    assert "loader_msgs/msg/YardMap" in names and "loader_msgs/msg/MotionRequest" in names
    for name in names:
        assert codec.schema_text(name)
        msg = sample_message(name)
        back = codec.decode(bytes(codec.encode(msg)), name)
        assert equal(msg, back), name
        assert not equal(msg, sample_message(name, 2)), name   # the check can tell values apart


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_decoding_garbage_raises_decode_error_only(payload):
    # any other exception fails the test; bytes that do decode give a message that re-encodes
    for name in ("loader_msgs/msg/LogArray", "sensor_msgs/msg/Image", "loader_msgs/msg/RgbdFrame"):
        try:
            msg = codec.decode(payload, name)
        except codec.DecodeError:
            continue
        assert equal(codec.decode(bytes(codec.encode(msg)), name), msg)


def test_decoding_a_truncated_message_raises_decode_error():
    data = bytes(codec.encode(sample_message("loader_msgs/msg/YardMap")))
    for cut in (0, 3, len(data) // 2, len(data) - 1):
        with pytest.raises(codec.DecodeError):
            codec.decode(data[:cut], "loader_msgs/msg/YardMap")


def test_service_over_real_zenoh(zenoh_ns, wall_config):
    z = procs.session()
    try:
        sub, inbox = procs.typed_sub(z, "cycle_events")
        send = procs.typed_pub(z, "cycle_command")
        with procs.running("tests.echo_service", service="echo", zsession=z) as proc:
            send(command("start", 7))
            event = inbox.get(timeout=10)
            assert event.to_state == "echo:start" and event.cycle == 7
            # garbage, a truncated message and an unusable message: counted, never fatal
            raw = z.declare_publisher(keys.lookup("cycle_command").expr,
                                      congestion_control=zenoh.CongestionControl.BLOCK)
            raw.put(b"\x00\x01garbage")
            raw.put(bytes(codec.encode(command("start")).obj)[:9])
            send(command(""))
            send(command("stop", 8))
            assert inbox.get(timeout=10).to_state == "echo:stop"
            # two publishers: their samples may interleave; and an answer goes out before its
            # counter moves: wait for the counters, then hold them to exact values
            health = procs.health_when(z, "echo", lambda h: h.messages_in >= 5 and h.malformed >= 3
                                       and h.messages_out >= 2)
            assert health.service == "echo" and health.status == "ok"
            assert health.messages_in == 5 and health.malformed == 3 and health.messages_out == 2
            assert proc.poll() is None
        assert proc.returncode == 0
    finally:
        z.close()


def test_liveliness_vanishes_after_kill(zenoh_ns, wall_config):
    z = procs.session()
    try:
        with procs.running("tests.echo_service", service="echo", zsession=z, check_exit=False) as proc:
            proc.kill()
            proc.wait()
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline:
                if not [r for r in z.liveliness().get("loader/alive/echo", timeout=0.3) if r.ok]:
                    break
            else:
                pytest.fail("liveliness token outlived its process")
    finally:
        z.close()


def test_unknown_config_setting_stops_the_service_with_its_name(tmp_path, zenoh_ns):
    import subprocess, sys
    bad = tmp_path / "bad.toml"
    bad.write_text('[echo]\npreffix = "x"\n')
    result = subprocess.run([sys.executable, "-m", "tests.echo_service", "--config", str(bad)],
                            cwd=procs.ROOT, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert "unknown setting 'preffix'" in result.stderr and "bad.toml" in result.stderr


def test_multicast_scouting_from_the_environment_is_a_boolean_or_refused():
    env = {"LOADER_ZENOH_MULTICAST_SCOUTING": "false"}
    assert cfg.zenoh_settings({}, "t", env).multicast_scouting is False
    assert cfg.zenoh_settings({}, "t", {"LOADER_ZENOH_MULTICAST_SCOUTING": "True"}).multicast_scouting is True
    with pytest.raises(cfg.ConfigError, match="LOADER_ZENOH_MULTICAST_SCOUTING='maybe': expected true or false"):
        cfg.zenoh_settings({}, "t", {"LOADER_ZENOH_MULTICAST_SCOUTING": "maybe"})
