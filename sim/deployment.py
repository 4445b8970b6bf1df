"""How an evaluation deploys the stack: a config/sim.toml with some settings replaced, its own
Zenoh namespace and CAN bus, the verifier its weights allow, and the bunk's truth."""
from __future__ import annotations

import math
import signal
import tomllib
from pathlib import Path

from canbus.bus import isolated_env
from runtime.config import dump_toml
from crane import description as desc

ROOT = Path(__file__).resolve().parent.parent


def run_config(path: Path, overrides: dict[str, dict], base: Path = ROOT / "config" / "sim.toml") -> Path:
    """`base` (config/sim.toml) with some settings replaced, written to `path`."""
    doc = tomllib.loads(Path(base).read_text())
    for section, values in overrides.items():
        node = doc
        for part in section.split("."):
            node = node.setdefault(part, {})
        node.update(values)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(dump_toml(doc))
    tomllib.loads(path.read_text())   # what we wrote must read back
    return path


def namespace_env(namespace: str) -> dict[str, str]:
    """Run a stack in its own Zenoh namespace (the launcher's session and every service it starts
    get it through Stack(env=...)) and on its own simulated CAN bus: udp_multicast
    is not namespaced, so two stacks on one group and port would drive each other's crane."""
    return {"LOADER_ZENOH_NAMESPACE": namespace, **isolated_env(namespace)}


def parse_overrides(items: list[str]) -> dict[str, dict]:
    """--set section.key=value (value in TOML syntax, else a string) as run_config overrides."""
    overrides: dict[str, dict] = {}
    for item in items:
        name, sep, text = item.partition("=")
        section, dot, key = name.rpartition(".")
        if not sep or not dot or not key:
            raise SystemExit(f"--set {item!r}: expected section.key=value")
        try:
            value = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            value = text
        overrides.setdefault(section, {})[key] = value
    return overrides


def unknown_overrides(overrides: dict[str, dict], known: dict[str, type]) -> list[str]:
    """The `section.key` names of `overrides` that are no field of `known[section]` (a dataclass)."""
    return [f"{section}.{key}" for section, values in overrides.items() for key in values
            if section not in known or key not in known[section].__dataclass_fields__]


def merge(*tables: dict[str, dict]) -> dict[str, dict]:
    out: dict[str, dict] = {}
    for table in tables:
        for section, values in table.items():
            out.setdefault(section, {}).update(values)
    return out


COUNTING_WEIGHTS = ("counting.pt", "opening.pt")


def verification_plan(doc: dict) -> tuple[dict, list[str], str]:
    """Overrides and excluded services so a run verifies held logs with what is there: the
    counting service's grapple_state needs its trained networks; without them the pile is
    re-perceived instead (the coordinator's "perception" source) and counting is not started."""
    if doc.get("coordinator", {}).get("verify_source", "grapple_state") != "grapple_state":
        return {}, ["counting"], ""
    counting = doc.get("counting", {})
    weights = ROOT / counting.get("weights_dir", "models/counting/weights")
    missing = [f for f in (*COUNTING_WEIGHTS, counting.get("unet_file", "unet_rgbd.pt"))
               if not (weights / f).exists()]
    if not missing:
        return {}, [], ""
    return ({"coordinator": {"verify_source": "perception"}}, ["counting"],
            f"counting weights {', '.join(missing)} not in {weights}: verifying by re-perception")


# A log whose lowest point is this close to the ground has an end on it: not loaded, though its
# centroid may be over the bed (the plant leaves a log tipped over a bolster at 33-39 deg with its
# centroid at 0.84-0.92 m, which the centroid alone counted as loaded: yard seeds 205 and 206).
ON_THE_GROUND_M = 0.15


def in_bunk(position, lowest_z: float) -> bool:
    """Truth: a log centroid between the bunk's stakes, above its bed, and no end on the ground
    (`lowest_z`: the log's lowest point)."""
    b = desc.BUNK
    x, y, z = position
    return (abs(x - b.centre[0]) <= 0.5 * b.length + 0.5 and abs(y - b.centre[1]) <= 0.5 * b.width
            and z >= b.bed_height - 0.05 and lowest_z > ON_THE_GROUND_M)


def lowest_z(z: float, axis_z: float, length: float, diameter: float) -> float:
    """The lowest point of a cylinder with its centroid at height z and its axis' vertical
    component axis_z (the sine of its pitch)."""
    return z - 0.5 * length * abs(axis_z) - 0.5 * diameter * math.sqrt(max(0.0, 1.0 - axis_z ** 2))


def truth_in_bunk(log) -> bool:
    """A truth Log message's log in the bunk."""
    p = log.pose.position
    return in_bunk((p.x, p.y, p.z), lowest_z(p.z, math.sin(log.pitch), log.length, log.diameter))


def plant_log_in_bunk(log) -> bool:
    """A plant log (sim.plant.plant.LogState) in the bunk."""
    return in_bunk(log.position, lowest_z(log.position[2], log.rotation[2, 0], log.length, log.diameter))


def stop_on_sigterm() -> None:
    """Turn SIGTERM into SystemExit, so that a harness stopped by `kill` leaves its `with Stack`
    and stops the services it started (by default it died at once and left them all running)."""
    def stop(signum, _frame):
        raise SystemExit(128 + signum)
    signal.signal(signal.SIGTERM, stop)
