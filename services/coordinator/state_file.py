"""The coordinator's inventory kept across restarts (`[coordinator] state_file`).

Written durably: a temporary file in the same directory is written, flushed and fsynced, renamed
over the old file (atomic on POSIX) and the directory fsynced, so a power cut or a SIGKILL at any
moment leaves either the old inventory or the new one, never a torn file.

Read defensively: a file that cannot be read, is empty, truncated, not JSON, or holds fields of
the wrong type or unknown fields is refused with the reason; the coordinator then starts a fresh
inventory and logs the fault instead of dying on a traceback. The refused file is kept beside it
as `<name>.corrupt` for a person to look at (the next save would otherwise overwrite it). Fields
that a newer `Inventory` adds with a default may be missing from an older file.
"""
from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import tempfile
import types
import typing
from pathlib import Path
from typing import Any

from .machine import Inventory


class StateFileError(ValueError):
    """The state file's content is not an inventory."""


def load_inventory(path: str | os.PathLike | None) -> tuple[Inventory | None, str | None]:
    """(inventory, None) from a good file; (None, None) when none is kept or none exists yet;
    (None, reason) when the file is refused."""
    if not path:
        return None, None
    target = Path(path)
    try:
        raw = target.read_bytes()
    except FileNotFoundError:
        return None, None
    except OSError as exc:
        return None, f"{target}: cannot be read: {exc.strerror or exc}"
    try:
        return parse_inventory(raw), None
    except StateFileError as exc:
        reason = f"{target}: {exc}"
    kept = target.with_name(target.name + ".corrupt")
    try:
        os.replace(target, kept)
        reason += f" (kept as {kept.name})"
    except OSError:
        pass
    return None, reason


def parse_inventory(raw: bytes) -> Inventory:
    if not raw.strip():
        raise StateFileError("empty")
    try:
        data = json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise StateFileError(f"not text (byte {exc.start} is not UTF-8)") from None
    except json.JSONDecodeError as exc:
        raise StateFileError(f"not valid JSON, truncated or corrupt ({exc.msg} at line {exc.lineno} "
                             f"column {exc.colno} of {len(raw)} bytes)") from None
    if not isinstance(data, dict):
        raise StateFileError(f"expected a JSON object of inventory fields, got a {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(Inventory) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise StateFileError(f"unknown field(s) {', '.join(map(repr, unknown))} "
                             f"(an inventory has {', '.join(fields)})")
    missing = sorted(name for name, f in fields.items() if name not in data
                     and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING)
    if missing:
        raise StateFileError(f"missing field(s) {', '.join(map(repr, missing))}")
    hints = typing.get_type_hints(Inventory)
    values = {name: _check(hints[name], value, name) for name, value in data.items()}
    try:
        return Inventory(**values)
    except (TypeError, ValueError) as exc:
        raise StateFileError(str(exc)) from None


def _check(hint: Any, value: Any, where: str) -> Any:
    """value if it is of type hint (JSON's view of it: an int is a float, a list a tuple)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        for option in args:
            if option is not type(None):
                with contextlib.suppress(StateFileError):
                    return _check(option, value, where)
        raise StateFileError(f"{where}: {value!r} is not a {hint}")
    if origin in (list, tuple):
        if not isinstance(value, list):
            raise StateFileError(f"{where}: expected a list, got {_kind(value)}")
        if origin is tuple and args and args[-1] is not Ellipsis:   # fixed length, a type each
            if len(value) != len(args):
                raise StateFileError(f"{where}: expected {len(args)} values, got {len(value)}")
            return tuple(_check(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
        item = args[0] if args else Any
        items = [_check(item, v, f"{where}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin is dict:
        if not isinstance(value, dict):
            raise StateFileError(f"{where}: expected an object, got {_kind(value)}")
        vt = args[1] if len(args) == 2 else Any
        return {k: _check(vt, v, f"{where}.{k}") for k, v in value.items()}
    if hint is bool:
        if not isinstance(value, bool):
            raise StateFileError(f"{where}: expected true or false, got {_kind(value)}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise StateFileError(f"{where}: expected an integer, got {_kind(value)}")
        if value < 0:
            raise StateFileError(f"{where}: a count cannot be negative, got {value}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise StateFileError(f"{where}: expected a number, got {_kind(value)}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise StateFileError(f"{where}: expected a string, got {_kind(value)}")
        return value
    return value  # a type this check does not know: the dataclass gets it as JSON gave it


def _kind(value: Any) -> str:
    text = json.dumps(value)
    return f"{type(value).__name__} {text if len(text) <= 40 else text[:37] + '...'}"


def save_inventory(path: str | os.PathLike | None, inventory: Inventory) -> None:
    """Replace the state file by this inventory, atomically and durably ("" = not kept)."""
    if not path:
        return
    target = Path(path)
    directory = target.parent
    directory.mkdir(parents=True, exist_ok=True)
    data = json.dumps(dataclasses.asdict(inventory)).encode()
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=directory)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    # the rename itself must reach the disk too, or a power cut may bring back the old name
    dir_fd = os.open(directory, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)
