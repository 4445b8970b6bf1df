"""compose.yaml is the one stack definition: valid, complete, and runnable by the local launcher."""
import importlib.util
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from runtime.launcher import ComposeError, Stack, load_compose, local_services
from tests.procs import ROOT

COMPOSE = ROOT / "compose.yaml"


def test_compose_matches_the_compose_spec_schema():
    result = subprocess.run([sys.executable, "-m", "check_jsonschema", "--builtin-schema",
                             "vendor.compose-spec", str(COMPOSE)], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr


def test_every_service_is_a_module_with_health_restart_and_credentials():
    doc = load_compose(COMPOSE)
    router = (ROOT / "config/router/router.json5").read_text()
    assert doc["services"]["zenoh-router"]["image"].startswith("eclipse/zenoh")
    assert "7447:7447" in doc["services"]["zenoh-router"]["ports"]
    for spec in local_services(doc, ["sim", "view"]):
        module = spec.command[spec.command.index("-m") + 1]
        assert importlib.util.find_spec(module) is not None, f"{spec.name}: no module {module}"
        body = doc["services"][spec.name]
        assert body["restart"] in ("always", "unless-stopped", "on-failure"), spec.name
        assert body["healthcheck"]["test"][-1] == spec.name
        assert body["environment"]["LOADER_ZENOH_USER"] == spec.name
        assert f'"{spec.name}"' in router, f"{spec.name} has no subject in the router ACL"
        assert f"zenoh_{spec.name}" in doc["secrets"]


def test_dockerfile_installs_the_project():
    text = (ROOT / "Dockerfile").read_text()
    assert re.search(r"^FROM python:3\.11", text, re.M)
    assert "pip install" in text and "torch==2.13.0" in text


def echo_compose(tmp_path: Path, restart="always") -> Path:
    path = tmp_path / "compose.yaml"
    path.write_text(yaml.safe_dump({"services": {
        "zenoh-router": {"image": "eclipse/zenoh:1.10.2", "x-local": {"skip": True}},
        "echo": {"command": ["python", "-m", "tests.echo_service", "--config", "config/sim.toml"],
                 "restart": restart, "environment": {"LOADER_ZENOH_MODE": "client"}},
    }}))
    return path


def test_launcher_starts_restarts_and_stops(tmp_path, zenoh_ns, wall_config):
    with Stack(echo_compose(tmp_path), [], config=str(wall_config), log_dir=tmp_path, echo=lambda *_: None) as stack:
        assert stack.is_live("echo")
        first = stack.processes["echo"].proc.pid
        stack.kill("echo")
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not (stack.processes["echo"].restarts and stack.is_live("echo")):
            time.sleep(0.2)
        assert stack.processes["echo"].restarts == 1 and stack.processes["echo"].proc.pid != first
        assert "echo" in stack.status_table()
    assert stack.processes["echo"].proc.returncode == 0  # stopped by SIGTERM, cleanly


def test_launcher_refuses_unknown_services(tmp_path):
    with pytest.raises(ComposeError, match="no local service 'nope'"):
        Stack(echo_compose(tmp_path), [], only=["nope"])
    bad = tmp_path / "bad.yaml"
    bad.write_text("services: [")
    with pytest.raises(ComposeError, match="not valid YAML"):
        load_compose(bad)
