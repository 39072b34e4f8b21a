"""Hypothesis strategies of hostile payloads for every input key of the controller.

Imported by name (``tests/`` is on sys.path through its conftest): by the in-process lockstep
test and by the multi-process hostile test. Each strategy yields only payloads the controller
node must refuse (checked by :func:`refused`, which runs the node's own decoders): random
bytes, arbitrary JSON, valid messages with one field broken (removed, retyped, out of range,
non-finite, a vector of the wrong length, an unknown field, a wrong version), truncated and
oversized messages, deep nesting, non-UTF-8 strings, and (obstacles) a ``tracker`` frame the
controller has no transform for.
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any

from hypothesis import strategies as st

from controller.params import ControlParams
from controller.service import CONFIG_RANGES, SERVICE_KEYS
from controller.tick import CONFIG_KEYS
from transport.messages import (
    MAX_PAYLOAD_BYTES,
    MessageError,
    decode_goal,
    decode_joint_state,
    decode_json_object,
    decode_obstacles,
    decode_servo,
)

KINDS = ("joint_state", "obstacles", "servo", "goal", "config")
#: Keys a config query may name (anything else is refused as ``gains.<key>``).
CONFIG_NAMES = frozenset(
    {f.name for f in dataclasses.fields(ControlParams)}
    | set(CONFIG_KEYS)
    | set(SERVICE_KEYS)
    | set(CONFIG_RANGES)
)


def template(kind: str, n: int) -> dict[str, Any]:
    """A valid message of ``kind`` (n joints) as a JSON-ready dict."""
    head: dict[str, Any] = {"version": 1, "stamp": 1.0}
    if kind == "joint_state":
        return {**head, "q": [0.1] * n, "dq": [0.0] * n}
    if kind == "obstacles":
        obstacle = {"id": "o0", "position": [2.0, 2.0, 2.0], "radius": 0.04, "velocity": [0, 0, 0]}
        return {**head, "frame": "base", "obstacles": [obstacle]}
    if kind == "servo":
        return {**head, "frame": "base", "linear": [0.0, 0.0, 0.0], "angular": [0.0, 0.0, 0.0]}
    if kind == "goal":
        return {**head, "position": [0.3, 0.3, 0.3]}
    return {"k_e": 2.0}


def refused(kind: str, payload: bytes, n: int) -> str | None:
    """How the controller node refuses ``payload`` on ``kind``: ``"decode"`` (a MessageError,
    counted in ``rejected_messages``), ``"service"`` (decodes but the service refuses it:
    counted for obstacles, a refused reply for config), or None when it would be taken."""
    try:
        if kind == "joint_state":
            decode_joint_state(payload, n=n)
        elif kind == "obstacles":
            msg = decode_obstacles(payload)
            return "service" if msg.frame == "tracker" else None
        elif kind == "servo":
            decode_servo(payload)
        elif kind == "goal":
            decode_goal(payload)
        else:
            obj = decode_json_object(payload)
            if obj is None:
                return None  # an empty payload reads the config
            return "service" if obj and set(obj) - CONFIG_NAMES else None
    except MessageError:
        return "decode"
    return None


_scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([1e3, -1e3, 1e12, 1e300, -0.0, 101.0, 51.0, 11.0]),
    st.text(max_size=80),
)
json_values = st.recursive(
    _scalars,
    lambda kids: st.one_of(
        st.lists(kids, max_size=8), st.dictionaries(st.text(max_size=12), kids, max_size=6)
    ),
    max_leaves=24,
)


def _paths(value: Any, prefix: tuple = ()) -> list[tuple]:
    out = [prefix] if prefix else []
    if isinstance(value, dict):
        for k, v in value.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            out += _paths(v, (*prefix, i))
    return out


def _set(doc: Any, path: tuple, value: Any, delete: bool = False) -> None:
    for p in path[:-1]:
        doc = doc[p]
    if delete:
        del doc[path[-1]]
    else:
        doc[path[-1]] = value


def _dumps(doc: Any) -> bytes:
    return json.dumps(doc, allow_nan=True).encode()


@st.composite
def _mutated(draw: st.DrawFn, kind: str, n: int) -> bytes:
    doc = template(kind, n)
    paths = _paths(doc)
    how = draw(st.sampled_from(["replace", "delete", "unknown", "extend", "version"]))
    if how == "unknown":
        doc[draw(st.text(min_size=1, max_size=16))] = draw(json_values)
    elif how == "version":
        doc["version"] = draw(st.integers(min_value=-5, max_value=5) | json_values)
    else:
        path = draw(st.sampled_from(paths))
        if how == "delete":
            _set(doc, path, None, delete=True)
        elif how == "extend":
            parent: Any = doc
            for p in path[:-1]:
                parent = parent[p]
            target = parent[path[-1]]
            if isinstance(target, list):
                target.append(draw(_scalars))
            else:
                _set(doc, path, [target, target])
        else:
            _set(doc, path, draw(json_values))
    return _dumps(doc)


@st.composite
def _structural(draw: st.DrawFn, kind: str, n: int) -> bytes:
    valid = _dumps(template(kind, n))
    how = draw(st.sampled_from(["truncate", "oversize", "deep", "utf8", "flip"]))
    if how == "truncate":
        return valid[: draw(st.integers(min_value=0, max_value=len(valid) - 1))]
    if how == "oversize":
        pad = draw(st.integers(min_value=1, max_value=2048))
        return valid[:-1] + b" " * (MAX_PAYLOAD_BYTES + pad) + b"}"
    if how == "deep":
        depth = draw(st.integers(min_value=17, max_value=5000))
        return b"[" * depth + b"]" * draw(st.sampled_from([0, depth]))
    if how == "utf8":
        bad = draw(st.binary(min_size=1, max_size=4).map(lambda b: b"\xff" + b))
        return valid.replace(b'"stamp"', b'"' + bad + b'"', 1)
    i = draw(st.integers(min_value=0, max_value=len(valid) - 1))
    byte = draw(st.integers(min_value=0, max_value=255))
    return valid[:i] + bytes([byte]) + valid[i + 1 :]


def _tracker_frame(n: int) -> st.SearchStrategy[bytes]:
    doc = template("obstacles", n)
    doc["frame"] = "tracker"
    return st.just(_dumps(doc))


def _config_unknown() -> st.SearchStrategy[bytes]:
    names = st.text(min_size=1, max_size=20).filter(lambda k: k not in CONFIG_NAMES)
    return st.dictionaries(names, json_values, min_size=1, max_size=4).map(_dumps)


def hostile(kind: str, n: int) -> st.SearchStrategy[bytes]:
    """Payloads the controller node refuses on ``kind`` (one of :data:`KINDS`)."""
    parts = [
        st.binary(max_size=300),
        json_values.map(_dumps),
        _mutated(kind, n),
        _structural(kind, n),
    ]
    if kind == "obstacles":
        parts.append(_tracker_frame(n))
    if kind == "config":
        parts.append(_config_unknown())
    return st.one_of(parts).filter(lambda p: refused(kind, p, n) is not None)
