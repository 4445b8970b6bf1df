"""Process replay: every case under recordings/ runs its service on the recorded inputs and must
reproduce the recorded outputs; the harness itself must notice a changed output."""
import dataclasses
import time

import numpy as np
import pytest

from runtime.recording.process_replay import (differences, expected_counts, find_cases, load_case, plain,
                                              read, run_case, run_service)
from schemas import codec, keys
from tests.procs import ROOT
from tests.recording_helpers import config_with

CASES = find_cases()


def test_there_is_at_least_the_harness_case():
    assert any(p.parent.name == "echo" for p in CASES)


@pytest.mark.parametrize("case_file", CASES, ids=[str(p.parent.relative_to(p.parents[1])) for p in CASES])
def test_case_reproduces_its_recorded_outputs(case_file):
    case = load_case(case_file)
    result = run_case(case)
    if result.differences and (case.companions or case.mode == "paced"):
        # simulated CAN devices run on wall-time timers: on a starved host a node can miss its
        # heartbeat and be restarted mid-case; and a paced case's service can fall out of the
        # recorded schedule (the coordinator's, in a fresh-clone suite of session 25: 13 events of
        # 23, while it passes alone): one rerun, and the first run's differences are shown
        print("first run:\n" + "\n".join(result.differences[:20]))
        result = run_case(case)
    assert not result.differences, "\n".join(result.differences[:40]) + "\n" + result.run.service_output[-2000:]
    assert result.run.produced, "the case compares no outputs"


def test_harness_reports_a_changed_output(wall_config, tmp_path):
    changed = config_with(wall_config, tmp_path / "changed.toml", "echo", prefix="changed")
    result = run_case(load_case(ROOT / "recordings" / "echo"), config=changed)
    assert result.differences
    assert all(".to_state: 'echo:" in d and "!= 'changed:" in d for d in result.differences)


def test_outputs_recorded_after_the_next_input_do_not_make_the_harness_wait_out_its_timeout(tmp_path):
    """A recording can hold the first input's answer after the second input (the first frame
    loaded networks when it was cut), while the service now answers at once: the harness waits
    for the outputs due by each input, not per input, so it does not sit out timeout_s for an
    answer that already came (the counting case waited 120 s of its 129 s this way)."""
    case = dataclasses.replace(load_case(ROOT / "recordings" / "echo"), timeout_s=60.0)
    exprs = {keys.lookup(n).expr: n for n in case.inputs + case.outputs}
    messages = list(read(case.recording_path, set(exprs)))
    inputs = [m for m in messages if exprs[m.topic] in case.inputs]
    counts = expected_counts(case, inputs, [m for m in messages if exprs[m.topic] in case.outputs])
    assert len(counts) >= 2 and counts[0] == 1
    shifted = [0, counts[1] + 1] + counts[2:]
    began = time.monotonic()
    run = run_service(case, inputs, shifted)
    assert time.monotonic() - began < 30.0
    assert len(run.produced) == sum(counts)


def log(x, stamp=1.0, length=3.0):
    """A decoded-like message with a header (a cycle event carries one; Log does not)."""
    return codec.msgtype("geometry_msgs/msg/PoseStamped")(
        header=codec.header(stamp, "base"), pose=codec.pose([x, 0, length], [0, 0, 0, 1]))


def test_differences_tolerance_ignore_and_arrays():
    a, b = plain(log(1.0)), plain(log(1.0 + 1e-9, stamp=2.0))
    assert differences(a, b, ignore=["header.stamp"]) == []
    assert differences(a, b) == ["header.stamp.sec: 1 != 2"]
    assert differences(plain(log(1.0)), plain(log(1.1)), ignore=["header"]) == ["pose.position.x: 1.0 != 1.1"]
    assert differences(a, plain(log(1.0, length=4.0)), ignore=["header.*"]) == ["pose.position.z: 3.0 != 4.0"]
    x = np.array([1.0, np.nan, 3.0])
    assert differences({"d": x}, {"d": x.copy()}) == []
    assert differences({"d": x}, {"d": x + [0, 0, 1e-3]}) == ["d: 1 of 3 elements differ, first [2]: 3.0 != 3.001"]
    assert differences({"l": [1, 2]}, {"l": [1]}) == ["l: 2 items != 1 items"]
    assert differences({"l": [{"v": 1}]}, {"l": [{"v": 2}]}, ignore=["l.*.v"]) == []


def test_a_case_whose_last_names_no_output_is_refused(tmp_path):
    import pytest
    from runtime.config import ConfigError
    from runtime.recording.process_replay import compare_frames
    (tmp_path / "case.toml").write_text('service = "services.can_bridge"\nrecording = "x.mcap"\n'
                                        'inputs = ["joint_setpoints"]\noutputs = ["crane_faults"]\n'
                                        'last = ["joint_states"]\n')
    with pytest.raises(ConfigError, match=r"last \['joint_states'\] are not outputs"):
        load_case(tmp_path)
    (tmp_path / "case.toml").write_text('service = "services.can_bridge"\nrecording = "x.mcap"\n'
                                        'inputs = ["joint_setpoints"]\noutputs = ["crane_faults"]\n'
                                        'mode = "paced"\nspeed = 0.0\n')
    with pytest.raises(ConfigError, match=r"case.toml: speed 0.0 must be > 0"):
        load_case(tmp_path)
    # CAN frames: a masked counter byte and an unmasked change
    frames = [{"320": "0000020141", "191": "0102"}]
    assert compare_frames(frames, [{"320": "00000201ff", "191": "0102"}], {"320": "ffffffff00"}) == []
    assert compare_frames(frames, [{"320": "0000020141", "191": "0103"}], {"320": "ffffffff00"}) == \
        ["can_frames[0].191: 0102 != 0103"]
    assert compare_frames(frames, [{"191": "0102"}], {"320": ""}) == []


def test_a_case_changes_settings_of_the_wall_clock_config_and_refuses_a_config_beside_them(tmp_path):
    import shutil
    import tomllib

    from runtime.config import ConfigError
    from runtime.recording.process_replay import _config_file
    base = 'service = "services.can_bridge"\nrecording = "x.mcap"\ninputs = ["joint_setpoints"]\noutputs = ["crane_faults"]\n'
    (tmp_path / "case.toml").write_text(base + 'settings = {can_bridge = {heartbeat_timeout_s = 1.0}}\n')
    path = _config_file(load_case(tmp_path), None)
    doc = tomllib.loads(path.read_text())
    shutil.rmtree(path.parent)
    sim = tomllib.loads((ROOT / "config" / "sim.toml").read_text())
    assert doc["clock"]["source"] == "wall" and doc["can_bridge"]["heartbeat_timeout_s"] == 1.0
    assert doc["can_bridge"]["feedback_timeout_s"] == sim["can_bridge"]["feedback_timeout_s"]   # the rest kept
    (tmp_path / "case.toml").write_text(base + 'config = "c.toml"\nsettings = {can_bridge = {heartbeat_timeout_s = 1.0}}\n')
    with pytest.raises(ConfigError, match="name a config or change settings, not both"):
        load_case(tmp_path)
    (tmp_path / "case.toml").write_text(base + 'settings = {can_bridge = 1.0}\n')
    with pytest.raises(ConfigError, match="settings"):
        load_case(tmp_path)
