"""The JSON messages veer exchanges over Zenoh, and their validating decoders.

Every message is a :class:`msgspec.Struct` in SI units (m, rad, s, m/s, rad/s) that carries
``version`` (always :data:`PROTOCOL_VERSION`) and ``stamp`` (the sender's clock, s; by
convention ``time.time()``, used for logs only: freshness is judged by arrival time at the
receiver). Unknown fields are refused. Build messages with ``Type.new(...)``, which fills in
``version`` and ``stamp``, and send them with :func:`encode`.

Decoders (:func:`decode` and the ``decode_<kind>`` shorthands) check more than msgspec's types:
the payload size, ``version == 1``, every number finite and within the module's ``MAX_*``
bounds, vector lengths, norms, unit quaternions, unique obstacle ids. Every rejection raises
:class:`MessageError` and nothing else; its ``field`` is a dotted path such as
``obstacles[2].position``. Notes on msgspec's JSON decoder, checked in the tests: it has no
``NaN``/``Infinity`` literals and refuses numbers that overflow a float (``1e999``); it raises
``UnicodeDecodeError`` on a non-UTF-8 string and ``RecursionError`` on deep nesting, which the
decoders turn into MessageError; a duplicated object key keeps the last value. The encoder
writes a non-finite float as ``null``, so such a message is refused by the receiver.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated, Any, Literal, Self, TypeVar

import msgspec

from transport.errors import TransportError

PROTOCOL_VERSION = 1
"""The only ``version`` these decoders accept."""

MAX_PAYLOAD_BYTES = 64 * 1024
"""Largest payload accepted on every key but an Obstacles message with a point cloud."""
MAX_CLOUD_PAYLOAD_BYTES = 4 * 1024 * 1024
"""Largest Obstacles payload, when it carries a point cloud."""
MAX_CLOUD_POINTS = 100_000
MAX_OBSTACLES = 256
MAX_ID_CHARS = 64
"""Longest string obstacle id."""
MAX_NAME_CHARS = 64
"""Longest short text field (mode, law, solver, scenario, region and counter names)."""
MAX_TEXT_CHARS = 1024
"""Longest free-text field (reply messages and error descriptions)."""
MAX_JOINTS = 64
"""Longest q / dq accepted when the decoder is not told the number of joints."""
MAX_PLAN_POINTS = 10_000
MAX_COUNTERS = 64

MAX_JOINT_POSITION_RAD = 100.0
MAX_JOINT_VELOCITY_RAD_S = 100.0
MAX_POSITION_M = 100.0
"""Bound on each coordinate and on the norm of a position."""
MAX_OBSTACLE_SPEED_M_S = 50.0
"""Bound on each component and on the norm of an obstacle velocity."""
MAX_RADIUS_M = 10.0
MAX_SERVO_LINEAR_M_S = 10.0
"""Bound on each component and on the norm of a servo linear velocity."""
MAX_SERVO_ANGULAR_RAD_S = 20.0
"""Bound on each component and on the norm of a servo angular velocity."""
MAX_GOAL_SPEED_M_S = MAX_SERVO_LINEAR_M_S
QUATERNION_NORM_TOLERANCE = 1e-3
"""A goal orientation whose norm differs from 1 by more than this is refused."""
MAX_STAMP_S = 1e11
MAX_SEQ = 2**63 - 1
MAX_DURATION_S = 1e6
MAX_MEASURE = 1e9
"""Bound on telemetry measures (durations in us, slack, errors, distances)."""
MAX_JSON_DEPTH = 16
"""Deepest nesting accepted in a free-form JSON object (config, reply data)."""
MAX_JSON_INT = 2**63
"""Largest magnitude of an integer accepted in a free-form JSON object."""

TELEMETRY_COUNTERS = (
    "rejected_messages",
    "fallbacks",
    "stale_periods",
    "protective_stops",
    "skipped_states",
    "state_gaps",
)
"""Counter names the controller reports in :attr:`Telemetry.counters` (others may be added).
``state_gaps`` counts joint states that arrived more than ``state_timeout`` after the one
before: the acceleration limit restarted from the measured velocity there."""


def _bounded(limit: float) -> Any:
    return Annotated[float, msgspec.Meta(ge=-limit, le=limit)]


def _vector(limit: float, length: int) -> Any:
    return Annotated[list[_bounded(limit)], msgspec.Meta(min_length=length, max_length=length)]


Stamp = Annotated[float, msgspec.Meta(ge=0.0, le=MAX_STAMP_S)]
Seq = Annotated[int, msgspec.Meta(ge=0, le=MAX_SEQ)]
Name = Annotated[str, msgspec.Meta(min_length=1, max_length=MAX_NAME_CHARS)]
Text = Annotated[str, msgspec.Meta(max_length=MAX_TEXT_CHARS)]
Measure = Annotated[float, msgspec.Meta(ge=0.0, le=MAX_MEASURE)]
Signed = _bounded(MAX_MEASURE)
JointPositions = Annotated[
    list[_bounded(MAX_JOINT_POSITION_RAD)], msgspec.Meta(max_length=MAX_JOINTS)
]
JointVelocities = Annotated[
    list[_bounded(MAX_JOINT_VELOCITY_RAD_S)], msgspec.Meta(max_length=MAX_JOINTS)
]
Position = _vector(MAX_POSITION_M, 3)
Points3 = Annotated[list[Position], msgspec.Meta(max_length=MAX_PLAN_POINTS)]
Radius = Annotated[float, msgspec.Meta(ge=0.0, le=MAX_RADIUS_M)]
ObstacleId = (
    Annotated[str, msgspec.Meta(min_length=1, max_length=MAX_ID_CHARS)]
    | Annotated[int, msgspec.Meta(ge=-MAX_SEQ - 1, le=MAX_SEQ)]
)
Scalar = Text | int | float | bool | None

M = TypeVar("M", bound="Message")


class MessageError(TransportError, ValueError):
    """A received payload that is not a valid message of its key.

    Attributes:
        key_kind: What the payload was decoded as (``"joint_state"``, ``"obstacles"``, ...).
        field: Dotted path of the offending field (``"obstacles[2].position"``), or
            ``"payload"`` when the payload as a whole is wrong (size, encoding, JSON syntax).
        reason: Short text saying what was wrong and what is allowed.
    """

    def __init__(self, key_kind: str, field: str, reason: str) -> None:
        self.key_kind = key_kind
        self.field = field
        self.reason = reason
        super().__init__(f"{key_kind}: invalid {field}: {reason}")


class Message(msgspec.Struct, kw_only=True, forbid_unknown_fields=True, frozen=True):
    """Fields every message carries.

    Attributes:
        version: Protocol version, always :data:`PROTOCOL_VERSION`.
        stamp: Sender's clock when the message was made, s (``time.time()`` by convention).
    """

    version: Literal[1]
    stamp: Stamp

    @classmethod
    def new(cls, *, stamp: float | None = None, **fields: Any) -> Self:
        """The message with ``version`` set and ``stamp`` = ``time.time()`` unless given."""
        return cls(
            version=PROTOCOL_VERSION, stamp=time.time() if stamp is None else stamp, **fields
        )


class _Part(msgspec.Struct, kw_only=True, forbid_unknown_fields=True, frozen=True):
    """A struct nested inside a message (no version, no stamp)."""


class JointState(Message, kw_only=True):
    """Measured joint state of the robot, on ``joint_state``.

    Attributes:
        q: Joint positions, (n,) rad (m for prismatic joints).
        dq: Joint velocities, (n,) rad/s.
        status: The robot's safety state.
    """

    q: JointPositions
    dq: JointVelocities
    status: Literal["ok", "protective_stop", "emergency_stop"] = "ok"


class JointCommand(Message, kw_only=True):
    """Joint velocity command from the controller, on ``joint_command``.

    Attributes:
        seq: Command counter, increasing by one per command.
        dq: Commanded joint velocities, (n,) rad/s.
        mode: ``"full"`` (whole-body task) or ``"reduced"`` (fallback).
        law: Name of the control law that produced ``dq``.
        state_stamp: ``stamp`` of the JointState the command was computed from, s.
    """

    seq: Seq
    dq: JointVelocities
    mode: Literal["full", "reduced"]
    law: Name
    state_stamp: Stamp


class Obstacle(_Part, kw_only=True):
    """One tracked spherical obstacle.

    Attributes:
        id: Tracker id, a string (at most MAX_ID_CHARS) or an integer, unique in its message.
        position: Centre, (3,) m, in the frame of the enclosing message; norm <= MAX_POSITION_M.
        velocity: Centre velocity, (3,) m/s, or None when unknown; norm <=
            MAX_OBSTACLE_SPEED_M_S.
        radius: Sphere radius, m, in [0, MAX_RADIUS_M].
    """

    id: ObstacleId
    position: Position
    radius: Radius
    velocity: _vector(MAX_OBSTACLE_SPEED_M_S, 3) | None = None


class Cloud(_Part, kw_only=True):
    """A point cloud, each point a sphere of the same radius.

    Attributes:
        radius: Radius of every point, m, in [0, MAX_RADIUS_M].
        xyz: Points flattened as x0, y0, z0, x1, ... (3k,) m; at most MAX_CLOUD_POINTS points.
    """

    radius: Radius
    xyz: Annotated[list[_bounded(MAX_POSITION_M)], msgspec.Meta(max_length=3 * MAX_CLOUD_POINTS)]


class Obstacles(Message, kw_only=True):
    """The obstacles one source sees now, on ``obstacles`` or ``obstacles/<source>``.

    Each message replaces the source's previous one.

    Attributes:
        frame: ``"base"`` (robot base frame) or ``"tracker"`` (the tracker's frame, mapped to the
            base frame by the controller's calibration).
        obstacles: At most MAX_OBSTACLES spheres.
        cloud: Optional point cloud.
    """

    frame: Literal["base", "tracker"]
    obstacles: Annotated[list[Obstacle], msgspec.Meta(max_length=MAX_OBSTACLES)]
    cloud: Cloud | None = None


class Servo(Message, kw_only=True):
    """Cartesian tool velocity request from an operator, on ``servo``.

    Attributes:
        frame: Frame the twist is expressed in: ``"base"`` or ``"tool"``.
        linear: Linear velocity, (3,) m/s; norm <= MAX_SERVO_LINEAR_M_S.
        angular: Angular velocity, (3,) rad/s; norm <= MAX_SERVO_ANGULAR_RAD_S.
    """

    frame: Literal["base", "tool"]
    linear: _vector(MAX_SERVO_LINEAR_M_S, 3)
    angular: _vector(MAX_SERVO_ANGULAR_RAD_S, 3)


class GoalRequest(Message, kw_only=True):
    """A new tool goal, sent as the payload of a query on ``goal``.

    Attributes:
        position: Goal tool position in the base frame, (3,) m.
        orientation: Goal tool orientation as a quaternion (w, x, y, z), or None to keep the
            current one. The decoder refuses a norm off 1 by more than
            QUATERNION_NORM_TOLERANCE and returns it normalised.
        v_max: Speed limit along the path, m/s, in (0, MAX_GOAL_SPEED_M_S], or None for the
            controller's default.
    """

    position: Position
    orientation: _vector(2.0, 4) | None = None
    v_max: Annotated[float, msgspec.Meta(gt=0.0, le=MAX_GOAL_SPEED_M_S)] | None = None


class Telemetry(Message, kw_only=True):
    """One controller period's summary, on ``telemetry``.

    Attributes:
        seq: Telemetry counter.
        mode: Controller mode (``"full"``, ``"reduced"``, ``"hold"``, ...).
        law: Control law name.
        solver: QP solver name, None for laws without one.
        enabled: Whether commands are being sent.
        scenario: Loaded scenario name, or None.
        supervisor: Supervisor verdict (``"ok"`` or the reason it intervened).
        min_dist_m: Smallest robot-obstacle distance, m (negative when penetrating), or None
            without obstacles.
        closest_region: Robot region closest to an obstacle, or None.
        slack: QP constraint slack used this period (unitless, >= 0).
        tick_us: Whole period's compute time, us.
        solve_us: Solver time, us.
        tool_error_m: Tool position error to the reference, m.
        tool_error_rad: Tool orientation error to the reference, rad.
        q: Joint positions, (n,) rad.
        dq: Commanded joint velocities, (n,) rad/s.
        tool_pose: Tool pose in the base frame, (7,): x, y, z (m), qw, qx, qy, qz.
        counters: Running totals since start, by name (see TELEMETRY_COUNTERS).
        servo_angular_ignored: The last servo twist had an angular part that Reduced mode
            ignored.
        ref_pose: The reference pose the last tick tracked, (7,) as ``tool_pose``, or None
            before the first tick.
        plan_seq: ``plan_seq`` of the last plan the controller published, or None before
            its first: a page whose plan is another (a late join, a lost message) asks the
            ``plan`` queryable for it.
    """

    seq: Seq
    mode: Name
    law: Name
    solver: Name | None
    enabled: bool
    scenario: Name | None
    supervisor: Text
    min_dist_m: Signed | None
    closest_region: Name | None
    slack: Measure
    tick_us: Measure
    solve_us: Measure
    tool_error_m: Measure
    tool_error_rad: Measure
    q: JointPositions
    dq: JointVelocities
    tool_pose: _vector(MAX_POSITION_M, 7)
    counters: Annotated[
        dict[Name, Annotated[int, msgspec.Meta(ge=0, le=MAX_SEQ)]],
        msgspec.Meta(max_length=MAX_COUNTERS),
    ]
    servo_angular_ignored: bool = False
    ref_pose: _vector(MAX_POSITION_M, 7) | None = None
    plan_seq: Seq | None = None


class Plan(Message, kw_only=True):
    """The planned tool path to the current goal, on ``plan``.

    Attributes:
        raw: Path found by the potential-field planner, (N, 3) m, base frame.
        curve: Smoothed Bezier curve sampled at K points, (K, 3) m, base frame.
        duration_s: Time to follow ``curve``, s.
        length_m: Length of ``curve``, m.
        goal: Goal position, (3,) m.
        plan_seq: The controller's plan counter (1 for its first plan, one more for each
            new plan), or None from a sender that does not number its plans.
    """

    raw: Points3
    curve: Points3
    duration_s: Annotated[float, msgspec.Meta(ge=0.0, le=MAX_DURATION_S)]
    length_m: Annotated[float, msgspec.Meta(ge=0.0, le=MAX_MEASURE)]
    goal: Position
    plan_seq: Seq | None = None


class ErrorInfo(_Part, kw_only=True):
    """What a refused query got wrong.

    Attributes:
        field: Dotted name of the field (``"gains.k_e"``).
        value: The value given; a list or object is sent as its JSON text.
        valid: What would have been accepted, as text.
    """

    field: Text
    value: Scalar
    valid: Text


class Reply(Message, kw_only=True):
    """Answer to a query on ``goal`` or ``config``.

    ``{"ok": true, "data": {...}}`` on success, ``{"ok": false, "error": {...}, "message":
    "..."}`` on refusal (plus ``version`` and ``stamp``).

    Attributes:
        ok: Whether the query was accepted.
        data: On success, the resulting state (the whole config, the accepted goal, ...), a
            JSON object checked like :func:`decode_json_object`.
        error: On refusal, which field was wrong; None when the refusal is not about a field.
        message: Human-readable text; required when ``ok`` is false.
    """

    ok: bool
    data: dict[str, Any] | None = None
    error: ErrorInfo | None = None
    message: Text | None = None


@dataclass(frozen=True)
class _Spec:
    kind: str
    decoder: msgspec.json.Decoder
    max_bytes: int
    allowed: dict[str, str]
    check: Callable[[Any, int | None, int], Any]


_PATH_AT = re.compile(r"^(?P<reason>.*?)(?: - at `\$(?P<path>[^`]*)`)?$", re.DOTALL)
_NAMED_FIELD = re.compile(r"^Object (?:missing required|contains unknown) field `(?P<name>.*)`$")
_LAST_NAME = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)(?:\[\d+\])*$")


def _fail(kind: str, field: str, reason: str) -> MessageError:
    return MessageError(kind, field, reason)


def _from_validation(spec: _Spec, error: msgspec.ValidationError) -> MessageError:
    """Map msgspec's ``"<reason> - at `$.a[2].b`"`` text onto (field, reason)."""
    match = _PATH_AT.match(str(error))
    reason = match.group("reason") if match else str(error)
    path = (match.group("path") if match else None) or ""
    path = path.removeprefix(".")
    named = _NAMED_FIELD.match(reason)
    if named is not None:
        path = f"{path}.{named.group('name')}" if path else named.group("name")
    field = path or "payload"
    if reason == "Number out of range":
        reason = "number out of range, expected a finite float"
    last = _LAST_NAME.search(field)
    if last is not None and last.group(1) in spec.allowed and reason.startswith("Invalid enum"):
        reason = f"{reason}, expected one of {spec.allowed[last.group(1)]}"
    return _fail(spec.kind, field, reason)


def _decode(spec: _Spec, payload: bytes, n: int | None) -> Any:
    size = len(payload)
    if size > spec.max_bytes:
        raise _fail(spec.kind, "payload", f"{size} bytes, at most {spec.max_bytes} allowed")
    try:
        msg = spec.decoder.decode(payload)
    except msgspec.ValidationError as e:
        raise _from_validation(spec, e) from None
    except msgspec.DecodeError as e:
        raise _fail(spec.kind, "payload", f"malformed JSON: {e}") from None
    except UnicodeDecodeError as e:
        raise _fail(spec.kind, "payload", f"a string is not UTF-8: {e.reason}") from None
    except RecursionError:
        raise _fail(spec.kind, "payload", "nested too deeply") from None
    return spec.check(msg, n, size)


def _check_length(kind: str, field: str, values: list[float], n: int | None) -> None:
    if n is not None and len(values) != n:
        raise _fail(kind, field, f"length {len(values)}, expected {n}")


def _check_norm(kind: str, field: str, values: list[float], limit: float) -> None:
    norm = math.hypot(*values)
    if not norm <= limit:
        raise _fail(kind, field, f"norm {norm:.6g}, at most {limit:g} allowed")


def _check_joint_state(msg: JointState, n: int | None, size: int) -> JointState:
    _check_length("joint_state", "q", msg.q, n)
    _check_length("joint_state", "dq", msg.dq, len(msg.q))
    return msg


def _check_joint_command(msg: JointCommand, n: int | None, size: int) -> JointCommand:
    _check_length("joint_command", "dq", msg.dq, n)
    return msg


def _check_obstacles(msg: Obstacles, n: int | None, size: int) -> Obstacles:
    kind = "obstacles"
    if msg.cloud is None and size > MAX_PAYLOAD_BYTES:
        raise _fail(
            kind, "payload", f"{size} bytes, at most {MAX_PAYLOAD_BYTES} allowed without a cloud"
        )
    seen: set[tuple[type, str | int]] = set()
    for i, obstacle in enumerate(msg.obstacles):
        _check_norm(kind, f"obstacles[{i}].position", obstacle.position, MAX_POSITION_M)
        if obstacle.velocity is not None:
            _check_norm(kind, f"obstacles[{i}].velocity", obstacle.velocity, MAX_OBSTACLE_SPEED_M_S)
        tag = (type(obstacle.id), obstacle.id)
        if tag in seen:
            raise _fail(kind, f"obstacles[{i}].id", f"{obstacle.id!r} repeated, ids must be unique")
        seen.add(tag)
    if msg.cloud is not None and len(msg.cloud.xyz) % 3 != 0:
        raise _fail(kind, "cloud.xyz", f"length {len(msg.cloud.xyz)}, expected a multiple of 3")
    return msg


def _check_servo(msg: Servo, n: int | None, size: int) -> Servo:
    _check_norm("servo", "linear", msg.linear, MAX_SERVO_LINEAR_M_S)
    _check_norm("servo", "angular", msg.angular, MAX_SERVO_ANGULAR_RAD_S)
    return msg


def _check_goal(msg: GoalRequest, n: int | None, size: int) -> GoalRequest:
    _check_norm("goal", "position", msg.position, MAX_POSITION_M)
    if msg.orientation is None:
        return msg
    norm = math.sqrt(math.fsum(c * c for c in msg.orientation))
    if not abs(norm - 1.0) <= QUATERNION_NORM_TOLERANCE:
        raise _fail(
            "goal",
            "orientation",
            f"norm {norm:.6g}, expected a unit quaternion (w, x, y, z) within "
            f"{QUATERNION_NORM_TOLERANCE:g}",
        )
    return msgspec.structs.replace(msg, orientation=[c / norm for c in msg.orientation])


def _check_telemetry(msg: Telemetry, n: int | None, size: int) -> Telemetry:
    _check_length("telemetry", "q", msg.q, n)
    _check_length("telemetry", "dq", msg.dq, len(msg.q))
    return msg


def _check_plan(msg: Plan, n: int | None, size: int) -> Plan:
    return msg


def _check_json(kind: str, field: str, value: Any, depth: int) -> None:
    """Refuse non-finite floats, huge integers and deep nesting in decoded JSON."""
    if depth > MAX_JSON_DEPTH:
        raise _fail(kind, field, f"nested deeper than {MAX_JSON_DEPTH} levels")
    if isinstance(value, float):
        if not math.isfinite(value):
            raise _fail(kind, field, "not a finite number")
    elif isinstance(value, bool):
        return
    elif isinstance(value, int):
        if abs(value) > MAX_JSON_INT:
            raise _fail(kind, field, "integer beyond +-2**63")
    elif isinstance(value, dict):
        for k, v in value.items():
            _check_json(kind, f"{field}.{k}" if field else k, v, depth + 1)
    elif isinstance(value, list):
        for i, v in enumerate(value):
            _check_json(kind, f"{field}[{i}]", v, depth + 1)


def _check_reply(msg: Reply, n: int | None, size: int) -> Reply:
    if msg.ok and msg.error is not None:
        raise _fail("reply", "error", "present with ok=true, allowed only with ok=false")
    if not msg.ok and msg.message is None:
        raise _fail("reply", "message", "missing, required with ok=false")
    if msg.data is not None:
        _check_json("reply", "data", msg.data, 1)
    if msg.error is not None and isinstance(msg.error.value, float):
        _check_json("reply", "error.value", msg.error.value, 1)
    return msg


def _spec(
    kind: str,
    message_type: type,
    check: Callable[[Any, int | None, int], Any],
    max_bytes: int = MAX_PAYLOAD_BYTES,
    **allowed: str,
) -> _Spec:
    return _Spec(
        kind, msgspec.json.Decoder(message_type), max_bytes, {"version": "1", **allowed}, check
    )


_SPECS: dict[type, _Spec] = {
    JointState: _spec(
        "joint_state", JointState, _check_joint_state, status="ok, protective_stop, emergency_stop"
    ),
    JointCommand: _spec("joint_command", JointCommand, _check_joint_command, mode="full, reduced"),
    Obstacles: _spec(
        "obstacles", Obstacles, _check_obstacles, MAX_CLOUD_PAYLOAD_BYTES, frame="base, tracker"
    ),
    Servo: _spec("servo", Servo, _check_servo, frame="base, tool"),
    GoalRequest: _spec("goal", GoalRequest, _check_goal),
    Telemetry: _spec("telemetry", Telemetry, _check_telemetry),
    Plan: _spec("plan", Plan, _check_plan),
    Reply: _spec("reply", Reply, _check_reply),
}
_OBJECT_DECODER = msgspec.json.Decoder(dict[str, Any])
_ENCODER = msgspec.json.Encoder()

MESSAGE_TYPES: tuple[type[Message], ...] = tuple(_SPECS)
"""Every message type :func:`decode` accepts."""


def key_kind(message_type: type[Message]) -> str:
    """The ``key_kind`` MessageError reports for ``message_type`` (``"joint_state"``, ...)."""
    return _SPECS[message_type].kind


def decode(payload: bytes, message_type: type[M], *, n: int | None = None) -> M:
    """Decode and validate one message.

    Args:
        payload: The received bytes (JSON, UTF-8).
        message_type: One of MESSAGE_TYPES.
        n: Number of joints: when given, the q / dq vectors of JointState, JointCommand and
            Telemetry must have this length. Ignored by the other types.

    Raises:
        MessageError: The payload is not a valid ``message_type`` (never anything else for a
            bytes payload).
        KeyError: ``message_type`` is not one of MESSAGE_TYPES (a programming error).
    """
    return _decode(_SPECS[message_type], payload, n)


def decode_joint_state(payload: bytes, *, n: int | None = None) -> JointState:
    """:func:`decode` as a JointState; ``n`` is the expected number of joints."""
    return _decode(_SPECS[JointState], payload, n)


def decode_joint_command(payload: bytes, *, n: int | None = None) -> JointCommand:
    """:func:`decode` as a JointCommand; ``n`` is the expected number of joints."""
    return _decode(_SPECS[JointCommand], payload, n)


def decode_obstacles(payload: bytes) -> Obstacles:
    """:func:`decode` as Obstacles (up to MAX_CLOUD_PAYLOAD_BYTES with a cloud)."""
    return _decode(_SPECS[Obstacles], payload, None)


def decode_servo(payload: bytes) -> Servo:
    """:func:`decode` as a Servo request."""
    return _decode(_SPECS[Servo], payload, None)


def decode_goal(payload: bytes) -> GoalRequest:
    """:func:`decode` as a GoalRequest (orientation returned normalised)."""
    return _decode(_SPECS[GoalRequest], payload, None)


def decode_telemetry(payload: bytes, *, n: int | None = None) -> Telemetry:
    """:func:`decode` as Telemetry; ``n`` is the expected number of joints."""
    return _decode(_SPECS[Telemetry], payload, n)


def decode_plan(payload: bytes) -> Plan:
    """:func:`decode` as a Plan."""
    return _decode(_SPECS[Plan], payload, None)


def decode_reply(payload: bytes) -> Reply:
    """:func:`decode` as a query Reply."""
    return _decode(_SPECS[Reply], payload, None)


def decode_json_object(payload: bytes, *, kind: str = "config") -> dict[str, Any] | None:
    """A free-form JSON object (a ``config`` query's payload), or None for an empty payload.

    Only the envelope is checked here: size (MAX_PAYLOAD_BYTES), syntax, UTF-8, an object at
    the top, every float finite, integers within +-2**63, nesting at most MAX_JSON_DEPTH. The
    receiver validates the fields themselves.

    Raises:
        MessageError: With ``key_kind`` = ``kind``.
    """
    size = len(payload)
    if size == 0:
        return None
    if size > MAX_PAYLOAD_BYTES:
        raise _fail(kind, "payload", f"{size} bytes, at most {MAX_PAYLOAD_BYTES} allowed")
    try:
        obj = _OBJECT_DECODER.decode(payload)
    except msgspec.ValidationError as e:
        match = _PATH_AT.match(str(e))
        reason = match.group("reason") if match else str(e)
        raise _fail(kind, "payload", f"{reason}, expected a JSON object") from None
    except msgspec.DecodeError as e:
        raise _fail(kind, "payload", f"malformed JSON: {e}") from None
    except UnicodeDecodeError as e:
        raise _fail(kind, "payload", f"a string is not UTF-8: {e.reason}") from None
    except RecursionError:
        raise _fail(kind, "payload", "nested too deeply") from None
    _check_json(kind, "", obj, 0)
    return obj


def encode(msg: Message) -> bytes:
    """The JSON bytes of ``msg`` (a non-finite float is written as ``null``)."""
    return _ENCODER.encode(msg)
