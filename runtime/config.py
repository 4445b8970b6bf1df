"""Deployment configuration: one TOML file per deployment, one section per service.

Each service describes its section as a dataclass whose defaults are the documented defaults. A
setting that the dataclass does not know, or a value of the wrong type, is refused with its name and
the file it came from.
"""
from __future__ import annotations

import dataclasses
import json
import os
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin

T = TypeVar("T")

DEFAULT_CONFIG = Path(__file__).resolve().parent.parent / "config" / "sim.toml"
CONFIG_ENV = "LOADER_CONFIG"


class ConfigError(ValueError):
    """A configuration file or setting that cannot be used; the message says what and where."""


def config_path(path: str | os.PathLike | None = None) -> Path:
    return Path(path or os.environ.get(CONFIG_ENV) or DEFAULT_CONFIG)


def load_file(path: str | os.PathLike | None = None) -> dict[str, Any]:
    """Parse a deployment file; a missing or malformed file is refused with its path."""
    path = config_path(path)
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: configuration file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None


def section(doc: dict[str, Any], name: str, cls: type[T], source: str = "config") -> T:
    """The dotted section `name` of a parsed file as an instance of dataclass `cls`.

    A missing section gives the defaults; unknown or mistyped settings raise ConfigError.
    """
    node: Any = doc
    for part in name.split("."):
        node = node.get(part, {}) if isinstance(node, dict) else None
        if node is None:
            break
    if node is None:
        node = {}
    if not isinstance(node, dict):
        raise ConfigError(f"{source}: [{name}] must be a table, got {type(node).__name__}")
    return build(cls, node, f"{source}: [{name}]")


def build(cls: type[T], values: dict[str, Any], where: str) -> T:
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ConfigError(
            f"{where} unknown setting {unknown[0]!r} (known: {', '.join(sorted(fields))})"
        )
    kwargs = {name: _coerce(hints[name], value, f"{where} {name}") for name, value in values.items()}
    try:
        obj = cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where} {exc}") from None
    return obj


def _coerce(hint: Any, value: Any, where: str) -> Any:
    origin = get_origin(hint)
    args = get_args(hint)
    if hint is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        errors = []
        if value is None and type(None) in args:
            return None
        for option in args:
            if option is type(None):
                continue
            try:
                return _coerce(option, value, where)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0] if errors else f"{where}: no matching type")
    if origin is Literal:
        if value not in args:
            raise ConfigError(f"{where}: {value!r} is not one of {', '.join(map(repr, args))}")
        return value
    if dataclasses.is_dataclass(hint):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a table, got {type(value).__name__}")
        return build(hint, value, f"{where}.")
    if origin in (list, tuple):
        if not isinstance(value, list):
            raise ConfigError(f"{where}: expected a list, got {type(value).__name__}")
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise ConfigError(f"{where}: expected {len(args)} values, got {len(value)}")
            return tuple(_coerce(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
        item = args[0] if args else Any
        items = [_coerce(item, v, f"{where}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a table, got {type(value).__name__}")
        vt = args[1] if len(args) == 2 else Any
        return {k: _coerce(vt, v, f"{where}.{k}") for k, v in value.items()}
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    raise ConfigError(f"{where}: unsupported setting type {hint!r}")


@dataclasses.dataclass(frozen=True)
class ZenohSettings:
    # peer: processes find each other on this host; client: connect to the routers in `connect`.
    mode: Literal["peer", "client", "router"] = "peer"
    # Endpoints to connect to, e.g. ["tcp/192.168.1.10:7447"] for a router on the crane's computer.
    connect: list[str] = dataclasses.field(default_factory=list)
    # Endpoints to listen on; peer mode on loopback by default.
    listen: list[str] = dataclasses.field(default_factory=lambda: ["tcp/127.0.0.1:0"])
    # Network interface for multicast scouting ("lo" keeps discovery on this host; "auto" for a LAN).
    scouting_interface: str = "lo"
    multicast_scouting: bool = True
    # Prefix applied to every key by Zenoh itself; isolates concurrent stacks (tests) on one host.
    namespace: str = ""
    # usrpwd authentication against a secured router (see config/router/).
    user: str = ""
    password: str = ""
    shared_memory: bool = True


@dataclasses.dataclass(frozen=True)
class ClockSettings:
    # wall: the host clock (a real crane); sim: follow loader/sim/clock (use_sim_time).
    source: Literal["wall", "sim"] = "wall"


@dataclasses.dataclass(frozen=True)
class LoggingSettings:
    level: Literal["debug", "info", "warning", "error"] = "info"
    # json: one JSON object per line (machine-readable); text: for humans at a terminal.
    format: Literal["json", "text"] = "json"


ENV_OVERRIDES = {
    "LOADER_ZENOH_MODE": "mode",
    "LOADER_ZENOH_CONNECT": "connect",
    "LOADER_ZENOH_LISTEN": "listen",
    "LOADER_ZENOH_NAMESPACE": "namespace",
    "LOADER_ZENOH_USER": "user",
    "LOADER_ZENOH_PASSWORD": "password",
    "LOADER_ZENOH_MULTICAST_SCOUTING": "multicast_scouting",
}


def zenoh_settings(doc: dict[str, Any], source: str, environ: dict[str, str] | None = None) -> ZenohSettings:
    """[zenoh] with environment overrides (comma-separated lists), for multi-machine set-ups."""
    environ = os.environ if environ is None else environ
    values = dict(doc.get("zenoh", {}))
    password_file = environ.get("LOADER_ZENOH_PASSWORD_FILE")
    if password_file:  # compose secrets: the password never sits in the environment
        try:
            values["password"] = Path(password_file).read_text().strip()
        except OSError as exc:
            raise ConfigError(f"LOADER_ZENOH_PASSWORD_FILE={password_file}: {exc.strerror}") from None
    for env, name in ENV_OVERRIDES.items():
        if env in environ:
            raw = environ[env]
            if name in ("connect", "listen"):
                values[name] = [e for e in raw.split(",") if e]
            elif name == "multicast_scouting":
                if raw.lower() not in ("true", "false"):
                    raise ConfigError(f"{env}={raw!r}: expected true or false")
                values[name] = raw.lower() == "true"
            else:
                values[name] = raw
    return build(ZenohSettings, values, f"{source}: [zenoh]")


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as TOML")


def dump_toml(doc: dict) -> str:
    """TOML text of nested tables of scalars and lists (every table becomes a [section])."""
    lines: list[str] = []

    def table(prefix: str, node: dict) -> None:
        if prefix:
            lines.append(f"\n[{prefix}]")
        lines.extend(f"{k} = {_toml_value(v)}" for k, v in node.items() if not isinstance(v, dict))
        for k, v in node.items():
            if isinstance(v, dict):
                table(f"{prefix}.{k}" if prefix else k, v)

    table("", doc)
    return "\n".join(lines).lstrip() + "\n"
