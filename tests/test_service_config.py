"""Every process refuses a bad setting in its section: exit code 2, and stderr names the setting and
the file, before it opens Zenoh (it logs nothing).

Each case is config/sim.toml with one value of one section replaced (out of range or of the wrong
type). The processes start all at once (their imports are most of their cost) and each test checks
one of them.
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
import uuid

import pytest

from sim.deployment import run_config
from tests import procs

# id: (module, section, setting, bad value, what stderr must say besides the setting's name)
CASES = {
    "perception": ("services.perception", "perception", "grid_width", 8, "at least 32"),
    "clustering": ("services.clustering", "clustering", "distance_threshold", -1.0, "must be positive"),
    "rendering": ("services.rendering", "rendering", "image_size", "large", "expected an integer, got 'large'"),
    "grasp": ("services.grasp", "grasp", "depth_window", 4, "must be odd"),
    "counting": ("services.counting", "counting", "threads", 0, "at least 1"),
    "trajectory": ("services.trajectory", "trajectory", "control_rate_hz", 2.0, "at least 10"),
    "can_bridge": ("services.can_bridge", "can_bridge", "heartbeat_timeout_s", 0.0, "must be positive"),
    "can_bridge.bus": ("services.can_bridge", "can_bridge", "bus", {"interface": "carrier_pigeon"},
                       "'carrier_pigeon' is not one of"),
    "coordinator": ("services.coordinator", "coordinator", "mode", "unload", "'unload' is not one of 'load', 'pick'"),
    "coordinator.autostart": ("services.coordinator", "coordinator", "autostart", "yes", "expected true or false"),
    "recorder": ("services.recorder", "recorder", "queue_mib", 0.0, "must be positive"),
    "recorder.compression_level": ("services.recorder", "recorder", "compression_level", 1.5,
                                   "expected an integer, got 1.5"),
    "foxglove_bridge": ("services.foxglove_bridge", "foxglove_bridge", "port", 70000, "within 0..65535"),
    "ros2_bridge": ("services.ros2_bridge", "ros2_bridge", "domain_id", 300, "within 0..232"),
    "plant": ("sim.plant", "plant", "physics_hz", 0.0, "must be positive"),
    "viz": ("services.viz", "viz", "tf_hz", 0.0, "must be positive"),
}
EXIT_WITHIN_S = 60.0   # a refusal takes a second or two of CPU (the imports); the host may be busy


@pytest.fixture(scope="module")
def refusals(tmp_path_factory, once_per_run):
    """Start every case's process at once; case id -> (exit code, output, seconds, config path)."""
    return once_per_run("refusals", lambda: _start_with_bad_settings(tmp_path_factory))


def _start_with_bad_settings(tmp_path_factory):
    folder = tmp_path_factory.mktemp("bad_config")
    env = dict(os.environ, PYTHONPATH=str(procs.ROOT), PYTHONUNBUFFERED="1",
               # a process that did start must not meet anyone else's
               LOADER_ZENOH_NAMESPACE=f"test-{uuid.uuid4().hex[:10]}")
    env.pop("LOADER_CONFIG", None)
    started = {}
    for case, (module, section, setting, value, _) in CASES.items():
        path = run_config(folder / f"{case}.toml", {section: {setting: value}})
        log = tempfile.TemporaryFile(mode="w+")
        proc = subprocess.Popen([sys.executable, "-m", module, "--config", str(path)], cwd=procs.ROOT,
                                env=env, stdout=log, stderr=subprocess.STDOUT, text=True)
        started[case] = (proc, log, time.monotonic(), path)
    results = {}
    try:
        for case, (proc, log, began, path) in started.items():
            try:
                rc = proc.wait(timeout=max(0.1, began + EXIT_WITHIN_S - time.monotonic()))
            except subprocess.TimeoutExpired:
                rc = None
            results[case] = (rc, time.monotonic() - began, path, log)
    finally:
        for proc, *_ in started.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    out = {}
    for case, (rc, seconds, path, log) in results.items():
        log.seek(0)
        out[case] = (rc, log.read(), seconds, path)
        log.close()
    return out


@pytest.mark.parametrize("case", list(CASES))
def test_a_bad_setting_is_refused_with_exit_2_naming_it_and_the_file(refusals, case):
    module, section, setting, value, says = CASES[case]
    rc, output, seconds, path = refusals[case]
    assert rc is not None, f"{module} still ran {EXIT_WITHIN_S:.0f} s after start with {setting} = {value!r}:\n{output[-2000:]}"
    assert rc == 2, f"{module} exited {rc}:\n{output[-2000:]}"
    lines = output.strip().splitlines()
    (refusal,) = [line for line in lines if "refusing to start" in line] or [output]
    assert refusal.startswith(f"{section}: refusing to start: {path}: [{section}]"), output
    assert setting in refusal and says in refusal, refusal
    # nothing logged: it stopped before its logger, its session and its liveliness token
    assert not [line for line in lines if line.startswith("{")], output


def test_every_process_of_the_table_has_a_case():
    from schemas.processes import PROCESSES
    assert {p.module for p in PROCESSES.values()} == {module for module, *_ in CASES.values()}
