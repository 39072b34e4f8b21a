"""Messages: round trips, every rejection naming its field, and fuzzing of every decoder."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from typing import Any

import msgspec
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from transport import messages as m
from transport.messages import (
    Cloud,
    ErrorInfo,
    GoalRequest,
    JointCommand,
    JointState,
    MessageError,
    Obstacle,
    Obstacles,
    Plan,
    Reply,
    Servo,
    Telemetry,
)

STAMP = 1_700_000_000.25


def _telemetry(**over: Any) -> Telemetry:
    fields: dict[str, Any] = dict(
        seq=3, mode="full", law="qp", solver="osqp", enabled=True, scenario="s1",
        supervisor="ok", min_dist_m=0.2, closest_region="forearm", slack=0.0, tick_us=120.5,
        solve_us=80.0, tool_error_m=1e-3, tool_error_rad=2e-3, q=[0.1] * 6, dq=[0.0] * 6,
        tool_pose=[0.4, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0],
        counters={name: 0 for name in m.TELEMETRY_COUNTERS},
    )  # fmt: skip
    fields.update(over)
    return Telemetry.new(stamp=STAMP, **fields)


EXAMPLES: dict[type, m.Message] = {
    JointState: JointState.new(stamp=STAMP, q=[0.0, 1.5, -2.0], dq=[0.1, 0.0, -0.1]),
    JointCommand: JointCommand.new(
        stamp=STAMP, seq=7, dq=[0.0, 0.1, 0.2], mode="full", law="qp", state_stamp=STAMP - 0.01
    ),
    Obstacles: Obstacles.new(
        stamp=STAMP,
        frame="base",
        obstacles=[
            Obstacle(id=1, position=[0.5, 0.0, 0.3], radius=0.05),
            Obstacle(id="hand", position=[0.4, 0.1, 0.3], radius=0.08, velocity=[0.0, 0.1, 0]),
        ],
        cloud=Cloud(radius=0.01, xyz=[0.1, 0.2, 0.3, 0.4, 0.5, 0.6]),
    ),
    Servo: Servo.new(stamp=STAMP, frame="tool", linear=[0.1, 0, 0], angular=[0, 0, 0.5]),
    GoalRequest: GoalRequest.new(
        stamp=STAMP, position=[0.4, 0.2, 0.3], orientation=[1.0, 0, 0, 0], v_max=0.2
    ),
    Telemetry: _telemetry(),
    Plan: Plan.new(
        stamp=STAMP,
        raw=[[0.4, 0.0, 0.3], [0.45, 0.1, 0.3]],
        curve=[[0.4, 0.0, 0.3], [0.42, 0.05, 0.3], [0.45, 0.1, 0.3]],
        duration_s=2.0,
        length_m=0.11,
        goal=[0.45, 0.1, 0.3],
    ),
    Reply: Reply.new(stamp=STAMP, ok=True, data={"mode": "full", "gains": {"k_e": 2.0}}),
}


def _as_dict(msg: m.Message) -> dict[str, Any]:
    return json.loads(m.encode(msg))


HUGE = "__1e999__"
"""Placeholder written as the JSON number ``1e999`` (which overflows a float to inf)."""


def _dumps(d: dict[str, Any]) -> bytes:
    return json.dumps(d).replace(f'"{HUGE}"', "1e999").encode()


def _reject(message_type: type, payload: bytes | dict[str, Any], **kw: Any) -> MessageError:
    raw = payload if isinstance(payload, bytes) else _dumps(payload)
    with pytest.raises(MessageError) as info:
        m.decode(raw, message_type, **kw)
    assert info.value.key_kind == m.key_kind(message_type)
    assert info.value.field in str(info.value)
    return info.value


@pytest.mark.parametrize("message_type", list(EXAMPLES), ids=lambda t: t.__name__)
def test_round_trip(message_type: type) -> None:
    msg = EXAMPLES[message_type]
    assert m.decode(m.encode(msg), message_type) == msg


def test_shorthand_decoders_match_decode() -> None:
    pairs: list[tuple[Callable[[bytes], Any], type]] = [
        (m.decode_joint_state, JointState), (m.decode_joint_command, JointCommand),
        (m.decode_obstacles, Obstacles), (m.decode_servo, Servo), (m.decode_goal, GoalRequest),
        (m.decode_telemetry, Telemetry), (m.decode_plan, Plan), (m.decode_reply, Reply),
    ]  # fmt: skip
    for fn, t in pairs:
        assert fn(m.encode(EXAMPLES[t])) == EXAMPLES[t]


def test_new_fills_version_and_stamp() -> None:
    before = time.time()
    msg = JointState.new(q=[0.0], dq=[0.0])
    assert msg.version == m.PROTOCOL_VERSION and before <= msg.stamp <= time.time()
    assert msg.status == "ok"


def test_joint_count_is_checked_when_given() -> None:
    payload = m.encode(EXAMPLES[JointState])
    assert m.decode_joint_state(payload, n=3).q == [0.0, 1.5, -2.0]
    assert _reject(JointState, payload, n=7).field == "q"
    bad = _as_dict(EXAMPLES[JointState]) | {"dq": [0.0]}
    assert _reject(JointState, bad).field == "dq"
    assert _reject(JointCommand, m.encode(EXAMPLES[JointCommand]), n=6).field == "dq"
    assert _reject(Telemetry, m.encode(EXAMPLES[Telemetry]), n=7).field == "q"


def _with(message_type: type, path: str, value: Any) -> dict[str, Any]:
    """The example as a dict with the field at dotted ``path`` (``a.0.b``) set to ``value``."""
    d = _as_dict(EXAMPLES[message_type])
    parts = path.split(".")
    node: Any = d
    for part in parts[:-1]:
        node = node[int(part)] if isinstance(node, list) else node[part]
    last = parts[-1]
    if value is _DELETE:
        del node[last]
    elif isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value
    return d


_DELETE = object()

CASES = [
    # (type, path to change, new value, expected field)
    (JointState, "version", 2, "version"),
    (JointState, "version", "1", "version"),
    (JointState, "stamp", _DELETE, "stamp"),
    (JointState, "q", _DELETE, "q"),
    (JointState, "extra", 1, "extra"),
    (JointState, "q.1", HUGE, "q[1]"),
    (JointState, "q.1", 101.0, "q[1]"),
    (JointState, "dq.0", -1e3, "dq[0]"),
    (JointState, "q.0", "1.0", "q[0]"),
    (JointState, "q.0", True, "q[0]"),
    (JointState, "q.0", None, "q[0]"),
    (JointState, "q", [0.0] * 65, "q"),
    (JointState, "status", "fine", "status"),
    (JointState, "stamp", -1.0, "stamp"),
    (JointCommand, "seq", -1, "seq"),
    (JointCommand, "seq", 2**70, "seq"),
    (JointCommand, "mode", "fast", "mode"),
    (JointCommand, "law", "", "law"),
    (JointCommand, "law", "x" * 65, "law"),
    (JointCommand, "state_stamp", HUGE, "state_stamp"),
    (Obstacles, "frame", "world", "frame"),
    (Obstacles, "obstacles.1.position", [0.0, 0.0], "obstacles[1].position"),
    (Obstacles, "obstacles.1.position.2", HUGE, "obstacles[1].position[2]"),
    (Obstacles, "obstacles.1.position", [99.0, 99.0, 0.0], "obstacles[1].position"),
    (Obstacles, "obstacles.1.velocity", [40.0, 40.0, 0.0], "obstacles[1].velocity"),
    (Obstacles, "obstacles.1.velocity.0", 51.0, "obstacles[1].velocity[0]"),
    (Obstacles, "obstacles.1.velocity", [0.0, 0.0, 0.0, 0.0], "obstacles[1].velocity"),
    (Obstacles, "obstacles.0.radius", -0.1, "obstacles[0].radius"),
    (Obstacles, "obstacles.0.radius", 11.0, "obstacles[0].radius"),
    (Obstacles, "obstacles.0.radius", _DELETE, "obstacles[0].radius"),
    (Obstacles, "obstacles.0.colour", "red", "obstacles[0].colour"),
    (Obstacles, "obstacles.0.id", "x" * 65, "obstacles[0].id"),
    (Obstacles, "obstacles.0.id", 1.5, "obstacles[0].id"),
    (Obstacles, "obstacles.0.id", "hand", "obstacles[1].id"),
    (Obstacles, "cloud.xyz", [0.0] * 4, "cloud.xyz"),
    (Obstacles, "cloud.radius", 20.0, "cloud.radius"),
    (Servo, "frame", "world", "frame"),
    (Servo, "linear", [8.0, 8.0, 0.0], "linear"),
    (Servo, "linear.0", 11.0, "linear[0]"),
    (Servo, "angular", [15.0, 15.0, 0.0], "angular"),
    (Servo, "angular", [0.0, 0.0], "angular"),
    (GoalRequest, "position", [0.0, 0.0, 0.0, 1.0], "position"),
    (GoalRequest, "orientation", [0.9, 0.0, 0.0, 0.0], "orientation"),
    (GoalRequest, "orientation", [1.0, 0.0, 0.0], "orientation"),
    (GoalRequest, "v_max", 0.0, "v_max"),
    (GoalRequest, "v_max", 100.0, "v_max"),
    (GoalRequest, "stamp", _DELETE, "stamp"),
    (Telemetry, "tool_pose", [0.0] * 6, "tool_pose"),
    (Telemetry, "counters.fallbacks", -1, "counters"),
    (Telemetry, "enabled", 1, "enabled"),
    (Telemetry, "tick_us", -1.0, "tick_us"),
    (Plan, "raw.1", [0.0, 0.0], "raw[1]"),
    (Plan, "curve.0.2", HUGE, "curve[0][2]"),
    (Plan, "duration_s", -1.0, "duration_s"),
    (Reply, "ok", "yes", "ok"),
    (Reply, "ok", False, "message"),
    (Reply, "data", {"a": [1, {"b": 2**70}]}, "data.a[1].b"),
    (Reply, "error", {"field": "x", "value": 1, "valid": "y"}, "error"),
    (Reply, "error", {"field": "x", "value": 1, "valid": "y", "hint": 2}, "error.hint"),
]


@pytest.mark.parametrize(
    ("message_type", "path", "value", "field"),
    CASES,
    ids=[f"{t.__name__}-{p}-{f}" for t, p, _, f in CASES],
)
def test_rejection_names_the_field(message_type: type, path: str, value: Any, field: str) -> None:
    error = _reject(message_type, _with(message_type, path, value))
    assert error.field.startswith(field), (error.field, str(error))


def test_wrong_version_says_what_is_allowed() -> None:
    error = _reject(JointState, _with(JointState, "version", 2))
    assert "expected one of 1" in error.reason


def test_goal_orientation_is_normalised() -> None:
    goal = m.decode_goal(json.dumps(_with(GoalRequest, "orientation", [0, 0, 0, 1.0005])).encode())
    assert goal.orientation is not None and math.isclose(math.hypot(*goal.orientation), 1.0)


@pytest.mark.parametrize(
    "payload",
    [b"", b"{", b'{"version":1', b"\xff\xfe\x00", b"[]", b"null", b'"x"', b"{} x", b"NaN",
     b'{"version":1,"stamp":NaN,"q":[],"dq":[]}', b"[" * 5000 + b"]" * 5000,
     b'{"version":1,"stamp":1,"q":[],"dq":[],"status":"\xff"}'],
)  # fmt: skip
def test_malformed_payloads(payload: bytes) -> None:
    for message_type in m.MESSAGE_TYPES:
        _reject(message_type, payload)


def test_non_utf8_string_is_a_payload_error() -> None:
    error = _reject(JointState, b'{"version":1,"stamp":1,"q":[],"dq":[],"status":"\xff"}')
    assert error.field == "payload" and "UTF-8" in error.reason


def test_oversized_payloads() -> None:
    big = b" " * (m.MAX_PAYLOAD_BYTES + 1)
    for message_type in m.MESSAGE_TYPES:
        if message_type is not Obstacles:
            assert _reject(message_type, m.encode(EXAMPLES[message_type]) + big).field == "payload"
    padded = _as_dict(EXAMPLES[Obstacles]) | {"cloud": None}
    raw = json.dumps(padded).encode() + big
    assert "without a cloud" in _reject(Obstacles, raw).reason
    cloud = _with(Obstacles, "cloud.xyz", [0.1] * (3 * m.MAX_CLOUD_POINTS))
    assert len(m.decode_obstacles(json.dumps(cloud).encode()).cloud.xyz) == 3 * m.MAX_CLOUD_POINTS
    cloud = _with(Obstacles, "cloud.xyz", [0.1] * (3 * m.MAX_CLOUD_POINTS + 3))
    assert _reject(Obstacles, cloud).field == "cloud.xyz"
    assert _reject(Obstacles, b" " * (m.MAX_CLOUD_PAYLOAD_BYTES + 1)).field == "payload"
    many = _with(Obstacles, "obstacles", [
        {"id": i, "position": [0, 0, 0], "radius": 0.1} for i in range(m.MAX_OBSTACLES + 1)
    ])  # fmt: skip
    assert _reject(Obstacles, many).field == "obstacles"


def test_decode_json_object() -> None:
    assert m.decode_json_object(b"") is None
    assert m.decode_json_object(b'{"mode":"full","gains":{"k":[1,2.5]}}') == {
        "mode": "full",
        "gains": {"k": [1, 2.5]},
    }
    for payload, field in [
        (b"[1]", "payload"), (b'{"a":1e999}', "payload"), (b"{", "payload"),
        (b'{"a":"\xff"}', "payload"), (b'{"a":{"b":[123456789012345678901234567890]}}', "a.b[0]"),
        (b'{"a":' * 20 + b"1" + b"}" * 20, "a.a"), (b" " * (m.MAX_PAYLOAD_BYTES + 1), "payload"),
        (b'{"a":' * 3000 + b"1" + b"}" * 3000, "payload"),
    ]:  # fmt: skip
        with pytest.raises(MessageError) as info:
            m.decode_json_object(payload)
        assert info.value.key_kind == "config" and info.value.field.startswith(field)


def test_error_info_value_may_be_any_scalar() -> None:
    reply = Reply.new(ok=False, error=ErrorInfo(field="f", value=None, valid="v"), message="no")
    assert m.decode_reply(m.encode(reply)) == reply


def test_nonfinite_floats_are_encoded_as_null_and_refused() -> None:
    msg = JointState.new(q=[math.nan], dq=[0.0])
    assert _reject(JointState, m.encode(msg)).field == "q[0]"


# --- fuzzing -------------------------------------------------------------------------------

JSON = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**80), max_value=2**80)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=6), inner, max_size=5)
    ),
    max_leaves=10,
)

FIELD_NAMES = st.sampled_from(
    ["version", "stamp", "q", "dq", "status", "seq", "mode", "law", "state_stamp", "frame",
     "obstacles", "cloud", "id", "position", "velocity", "radius", "xyz", "linear", "angular",
     "orientation", "v_max", "ok", "data", "error", "message", "counters", "tool_pose", "raw"]
)  # fmt: skip


def _walk_floats(value: Any) -> list[float]:
    if isinstance(value, float):
        return [value]
    if isinstance(value, dict):
        return [f for v in value.values() for f in _walk_floats(v)]
    if isinstance(value, list):
        return [f for v in value for f in _walk_floats(v)]
    return []


def _assert_valid(msg: Any, n: int | None) -> None:
    """What every decoded message must satisfy."""
    assert msg.version == 1
    builtins = msgspec.to_builtins(msg)
    assert all(math.isfinite(f) for f in _walk_floats(builtins))
    if isinstance(msg, JointState | Telemetry):
        assert len(msg.q) == len(msg.dq) and (n is None or len(msg.q) == n)
    if isinstance(msg, JointCommand):
        assert n is None or len(msg.dq) == n
    if isinstance(msg, Obstacles):
        assert all(len(o.position) == 3 for o in msg.obstacles)
        assert all(o.velocity is None or len(o.velocity) == 3 for o in msg.obstacles)
        assert all(0 <= o.radius <= m.MAX_RADIUS_M for o in msg.obstacles)
        assert msg.cloud is None or len(msg.cloud.xyz) % 3 == 0
    if isinstance(msg, Servo):
        assert len(msg.linear) == 3 and len(msg.angular) == 3
    if isinstance(msg, GoalRequest):
        assert len(msg.position) == 3
        assert msg.orientation is None or math.isclose(math.hypot(*msg.orientation), 1.0)
    if isinstance(msg, Plan):
        assert all(len(p) == 3 for p in msg.raw + msg.curve)


def _decode_or_message_error(payload: bytes, message_type: type, n: int | None) -> None:
    try:
        msg = m.decode(payload, message_type, n=n)
    except MessageError:
        return
    _assert_valid(msg, n)


def _near_valid(message_type: type) -> st.SearchStrategy[bytes]:
    """The example with one field replaced, dropped or added (nested fields too)."""
    base = _as_dict(EXAMPLES[message_type])

    def mutate(args: tuple[Any, Any, Any, bool]) -> bytes:
        name, value, nested, drop = args
        d = json.loads(json.dumps(base))
        target = d
        if nested and message_type is Obstacles:
            target = d["obstacles"][1]
        if drop and name in target:
            del target[name]
        else:
            target[name] = value
        return json.dumps(d).encode()

    return st.tuples(FIELD_NAMES, JSON, st.booleans(), st.booleans()).map(mutate)


NUMBERS = (
    st.floats(min_value=-120, max_value=120)
    | st.floats(min_value=-1.0, max_value=1.0)
    | st.integers(min_value=-3, max_value=3)
    | st.sampled_from([0.0, -0.0, 1e308, -1e308, 5e-324])
)


@st.composite
def _perturbed(draw: st.DrawFn, message_type: type) -> bytes:
    """The example with its numbers redrawn near and beyond their bounds (often still valid)."""

    def walk(value: Any) -> Any:
        if isinstance(value, bool) or not isinstance(value, int | float | list | dict):
            return value
        if isinstance(value, int | float):
            return draw(NUMBERS) if draw(st.booleans()) else value
        if isinstance(value, list):
            return [walk(v) for v in value]
        return {k: walk(v) for k, v in value.items()}

    return json.dumps(walk(_as_dict(EXAMPLES[message_type]))).encode()


FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@pytest.mark.parametrize("message_type", list(EXAMPLES), ids=lambda t: t.__name__)
@FUZZ
@given(data=st.data())
def test_fuzz_every_decoder(message_type: type, data: st.DataObject) -> None:
    payload = data.draw(
        st.binary(max_size=200)
        | JSON.map(lambda v: json.dumps(v).encode())
        | _near_valid(message_type)
        | _perturbed(message_type),
        label="payload",
    )
    n = data.draw(st.none() | st.integers(min_value=0, max_value=8), label="n")
    _decode_or_message_error(payload, message_type, n)


@FUZZ
@given(payload=st.binary(max_size=200) | JSON.map(lambda v: json.dumps(v).encode()))
def test_fuzz_json_object(payload: bytes) -> None:
    try:
        obj = m.decode_json_object(payload)
    except MessageError:
        return
    assert obj is None or isinstance(obj, dict)
    assert all(math.isfinite(f) for f in _walk_floats(obj))
