"""Hypothesis strategies for CDR payloads that a key's subscriber must refuse, for fuzzing services.

`valid(msgtype)` builds well-formed messages of any type in the typestore (random values, short
sequences); `payloads(msgtype)` has a strategy per kind of garbage: random bytes, a valid message
of the type truncated or with bytes changed, a valid message of another type. Whether a draw
really fails to decode as the key's type is for the caller to check (`undecodable`): a mutation
may leave a valid message.
"""
from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from schemas import codec, keys

BASE, NAME, ARRAY, SEQUENCE = 1, 2, 3, 4   # rosbags Nodetype values

_DTYPES = {"bool": np.bool_, "byte": np.uint8, "char": np.uint8, "int8": np.int8, "uint8": np.uint8,
           "int16": np.int16, "uint16": np.uint16, "int32": np.int32, "uint32": np.uint32,
           "int64": np.int64, "uint64": np.uint64, "float32": np.float32, "float64": np.float64}
_TEXT = st.text(alphabet="abcxyz_/ {}:0123456789é", max_size=12)


def _scalar(name: str):
    if name == "string":
        return _TEXT
    if name == "bool":
        return st.booleans()
    dtype = np.dtype(_DTYPES[name])
    if dtype.kind == "f":
        return st.floats(width=8 * dtype.itemsize, allow_nan=True, allow_infinity=True)
    info = np.iinfo(dtype)
    return st.integers(int(info.min), int(info.max))


def _array(name: str, size: int | None):
    """A numeric array (numpy, as rosbags serializes them) or a list of strings."""
    counts = st.just(size) if size is not None else st.integers(0, 3)
    if name == "string":
        return counts.flatmap(lambda n: st.lists(_TEXT, min_size=n, max_size=n))
    return counts.flatmap(lambda n: st.lists(_scalar(name), min_size=n, max_size=n)).map(
        lambda values: np.array(values, dtype=_DTYPES[name]))


def _field(node):
    kind, sub = node
    if kind == BASE:
        return _scalar(sub[0])
    if kind == NAME:
        return valid(sub)
    element, size = sub
    if element[0] == BASE:
        return _array(element[1][0], size if kind == ARRAY else None)
    inner = _field(element)
    if kind == ARRAY:
        return st.lists(inner, min_size=size, max_size=size)
    return st.lists(inner, max_size=2)


_VALID: dict[str, st.SearchStrategy] = {}


def valid(msgtype: str) -> st.SearchStrategy:
    """Well-formed messages of `msgtype`, every field drawn at random."""
    if msgtype not in _VALID:
        _, fields = codec.typestore().fielddefs[msgtype]
        cls = codec.msgtype(msgtype)
        _VALID[msgtype] = st.deferred(lambda: st.fixed_dictionaries(
            {name: _field(node) for name, node in fields}).map(lambda kw: cls(**kw)))
    return _VALID[msgtype]


def encoded(msg) -> bytes:
    return bytes(codec.encode(msg).obj)


def undecodable(payload: bytes, msgtype: str) -> bool:
    try:
        codec.decode(payload, msgtype)
    except codec.DecodeError:
        return True
    return False


@st.composite
def _truncated(draw, msgtype):
    data = encoded(draw(valid(msgtype)))
    return data[:draw(st.integers(0, len(data) - 1))]


@st.composite
def _mutated(draw, msgtype):
    """Bytes overwritten, and often some inserted or cut out as well (shifting what follows)."""
    data = bytearray(encoded(draw(valid(msgtype))))
    for _ in range(draw(st.integers(1, 6))):
        data[draw(st.integers(0, len(data) - 1))] = draw(st.integers(0, 255))
    edit = draw(st.sampled_from(["none", "insert", "cut"]))
    at = draw(st.integers(0, len(data)))
    if edit == "insert":
        data[at:at] = draw(st.binary(min_size=1, max_size=8))
    elif edit == "cut":
        del data[at:at + draw(st.integers(1, 8))]
    return bytes(data)


def topic_types() -> list[str]:
    """The message types of the stack's topics: what a wrong-type payload is drawn from."""
    return sorted({k.msgtype for k in keys.KEYS.values() if k.kind == "topic"})


KINDS = ("random", "truncated", "mutated", "other_type")


def payloads(msgtype: str) -> dict[str, st.SearchStrategy[bytes]]:
    """Garbage for a subscriber of `msgtype`, by kind: random bytes, a valid message truncated,
    one with bytes changed, or a valid message of another of the stack's types."""
    others = [t for t in topic_types() if t != msgtype]
    return {"random": st.binary(max_size=256), "truncated": _truncated(msgtype),
            "mutated": _mutated(msgtype), "other_type": st.sampled_from(others).flatmap(valid).map(encoded)}
