"""Every section of the shipped deployment file belongs to someone and holds only known settings."""
import importlib

from runtime import config as cfg
from runtime.launcher import load_compose, local_services
from tests.procs import ROOT

SHARED = {
    "zenoh": "runtime.config:ZenohSettings",
    "clock": "runtime.config:ClockSettings",
    "logging": "runtime.config:LoggingSettings",
    "cameras": "sim.plant.settings:CameraSettings",
}


def settings_classes():
    classes = {}
    for name, path in SHARED.items():
        module, attr = path.split(":")
        classes[name] = getattr(importlib.import_module(module), attr)
    for spec in local_services(load_compose(), ["sim", "view"]):
        module = importlib.import_module(spec.command[spec.command.index("-m") + 1] + ".settings")
        classes[spec.name] = module.Settings
    return classes


def test_every_section_is_known_and_valid():
    doc = cfg.load_file(ROOT / "config" / "sim.toml")
    classes = settings_classes()
    unknown = sorted(set(doc) - set(classes))
    assert not unknown, f"config/sim.toml sections nobody reads: {unknown}"
    for name, cls in classes.items():
        cfg.section(doc, name, cls, "config/sim.toml")


def _defaults_repeated(values: dict, cls, where: str) -> list[str]:
    """The settings in `values` (a parsed section) equal to `cls`'s defaults, recursing into tables."""
    repeated = []
    default = cls()
    for name, value in values.items():
        if isinstance(value, dict):
            repeated += _defaults_repeated(value, type(getattr(default, name)), f"{where}.{name}")
        elif getattr(cfg.build(cls, {name: value}, where), name) == getattr(default, name):
            repeated.append(f"[{where}] {name}")
    return repeated


def test_the_deployment_file_holds_only_what_differs_from_the_defaults():
    doc = cfg.load_file(ROOT / "config" / "sim.toml")
    classes = settings_classes()
    repeated = [r for name in doc for r in _defaults_repeated(doc[name], classes[name], name)]
    assert not repeated, f"config/sim.toml repeats defaults (drop them): {repeated}"
