"""Shared by the recorder, replay and foxglove tests: configs, messages, waiting on Zenoh routes."""
from __future__ import annotations

import re
import time
from pathlib import Path

import numpy as np

from schemas import codec
from tests import procs


def config_with(base: Path, target: Path, section: str, **settings) -> Path:
    """A copy of a deployment file with [section] replaced by these settings."""
    text = re.sub(rf"(?ms)^\[{section}\]\n.*?(?=^\[|\Z)", "", base.read_text())
    lines = [f"\n[{section}]"]
    for name, value in settings.items():
        if isinstance(value, str):
            value = f'"{value}"'
        elif isinstance(value, bool):
            value = str(value).lower()
        elif isinstance(value, list):
            value = "[" + ", ".join(f'"{v}"' for v in value) + "]"
        lines.append(f"{name} = {value}")
    target.write_text(text + "\n".join(lines) + "\n")
    return target


def wait_matched(publisher, timeout: float = 10.0) -> None:
    """Block until a subscriber's route to this publisher exists (puts before that are lost)."""
    deadline = time.monotonic() + timeout
    while not publisher.matching_status.matching:
        if time.monotonic() > deadline:
            raise TimeoutError(f"no subscriber for {publisher.key_expr} within {timeout} s")
        time.sleep(0.02)


def health_detail(zsession, service: str) -> dict[str, str]:
    health = procs.query_health(zsession, service)
    assert health is not None, f"{service} did not answer its health query"
    return dict(item.split("=", 1) for item in health.detail.split())


def wait_detail(zsession, service: str, name: str, value: int, timeout: float = 15.0) -> dict:
    """The service's health detail once its counter `name` reached `value`; fails on timeout."""
    deadline = time.monotonic() + timeout
    while True:
        detail = health_detail(zsession, service)
        if int(detail[name]) >= value:
            return detail
        if time.monotonic() > deadline:
            raise AssertionError(f"{service} {name} stayed at {detail[name]} (< {value}) for {timeout} s: {detail}")
        time.sleep(0.1)


def command(text: str, cycle: int, t: float):
    return codec.msgtype("loader_msgs/msg/CycleCommand")(header=codec.header(t), command=text, cycle=cycle)


def depth_image(seed: int, t: float, width: int = 320, height: int = 240):
    rng = np.random.default_rng(seed)
    return codec.image_from_array(rng.uniform(0.5, 8.0, (height, width)).astype(np.float32),
                                  "32FC1", t, "crane_camera")


def encoded(msg) -> bytes:
    return bytes(codec.encode(msg).obj)
