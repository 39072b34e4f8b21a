"""``veer natnet --server IP``: OptiTrack rigid bodies as obstacles, through the ``natnet``
package (NatNet client, unicast by default).

Each data frame becomes one Obstacles message on ``obstacles/<--source>`` (``natnet``) with
``frame: "base"``: rigid body id → obstacle id, position mapped tracker → robot base with the
4×4 homogeneous transform of ``--transform`` (Scoccia et al. 2024, eq. 24:
``p_base = T_base_tracker · p_tracker``), radius ``--radius`` or a per-id ``--radius-of``,
velocity by finite difference of successive frames (the server's frame timestamps), None for
a body's first frame or after a gap. Bodies with ``tracking_valid`` false are dropped; a frame
with none tracked gives an empty list. ``--rate-limit HZ`` publishes at most that often
(velocities still use every frame).

The client binds its unicast data socket to every interface (``natnet`` 0.3), which is why
the tests run this node in a private network namespace.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import queue
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

from transport import messages as m
from transport.errors import TransportError
from transport.nodes import (
    add_session_arguments,
    node_keys,
    run_main,
    session_config,
    stop_on_signals,
)

log = logging.getLogger(__name__)

NODE_NAME = "natnet"
DEFAULT_SOURCE = "natnet"
DEFAULT_RADIUS_M = 0.1
MAX_VELOCITY_GAP_S = 0.1
"""A body unseen for longer than this gets no velocity on its next frame, s."""
FRAME_QUEUE = 64
"""Frames buffered between the natnet thread and the publishing loop (newest kept)."""
ORTHONORMAL_TOLERANCE = 1e-4
"""Largest |RᵀR - I| entry and |det R - 1| accepted in a transform."""
MAX_DURATION_S = 365 * 24 * 3600.0

Matrix4 = tuple[tuple[float, float, float, float], ...]
IDENTITY: Matrix4 = tuple(tuple(float(i == j) for j in range(4)) for i in range(4))


class TrackerConfigError(TransportError, ValueError):
    """A bad ``--transform`` file or radius table.

    Attributes:
        field: ``"transform"``, ``"radius"`` or ``"radius_of"``.
        value: The offending value.
    """

    def __init__(self, field: str, value: object, allowed: str) -> None:
        self.field = field
        self.value = value
        super().__init__(f"invalid {field}={value!r}: expected {allowed}")


def check_transform(rows: Any, where: str = "transform") -> Matrix4:
    """``rows`` as a 4×4 rigid transform (rotation orthonormal with det +1, last row 0 0 0 1).

    Raises:
        TrackerConfigError: Naming ``where`` and what is accepted.
    """
    import numpy as np

    want = "a 4x4 rigid transform [[R, t], [0, 0, 0, 1]] with R a rotation, t in m"
    try:
        T = np.asarray(rows, dtype=float)
    except (TypeError, ValueError):
        raise TrackerConfigError(where, rows, want) from None
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise TrackerConfigError(where, rows, want)
    R = T[:3, :3]
    if not np.allclose(T[3], (0.0, 0.0, 0.0, 1.0), rtol=0.0, atol=1e-9):
        raise TrackerConfigError(where, T[3].tolist(), "a last row of 0 0 0 1")
    if (
        np.max(np.abs(R.T @ R - np.eye(3))) > ORTHONORMAL_TOLERANCE
        or abs(np.linalg.det(R) - 1.0) > ORTHONORMAL_TOLERANCE
    ):
        raise TrackerConfigError(where, R.tolist(), f"a rotation (within {ORTHONORMAL_TOLERANCE})")
    return tuple(tuple(float(x) for x in row) for row in T)  # type: ignore[return-value]


def load_transform(path: Path) -> Matrix4:
    """``T_base_tracker`` from a file: JSON (a 4×4 list, or ``{"T_base_tracker": [...]}``) or
    4 lines of 4 numbers.

    Raises:
        TrackerConfigError: The file cannot be read or is not a rigid transform.
    """
    try:
        text = Path(path).read_text()
    except OSError as e:
        raise TrackerConfigError(
            "transform", str(path), f"a readable file ({e.strerror})"
        ) from None
    try:
        data: Any = json.loads(text)
    except json.JSONDecodeError:
        try:
            data = [[float(x) for x in line.split()] for line in text.splitlines() if line.strip()]
        except ValueError:
            raise TrackerConfigError(
                "transform", str(path), "JSON or 4 lines of 4 numbers"
            ) from None
    if isinstance(data, dict):
        data = data.get("T_base_tracker")
    return check_transform(data, "transform")


def parse_radius_of(items: Sequence[str] | None) -> dict[int, float]:
    """``["3=0.2", ...]`` as ``{3: 0.2}`` (rigid body id → radius, m)."""
    table: dict[int, float] = {}
    for item in items or ():
        key, sep, value = item.partition("=")
        try:
            body, radius = int(key), float(value)
        except ValueError:
            body, radius = -1, math.nan
        if not sep or not 0.0 <= radius <= m.MAX_RADIUS_M:
            raise TrackerConfigError("radius_of", item, f"ID=R with 0 <= R <= {m.MAX_RADIUS_M} m")
        table[body] = radius
    return table


class Body(NamedTuple):
    """One rigid body of a frame, tracker frame.

    Attributes:
        id: Rigid body id.
        position: (3,) m, tracker frame.
        valid: The tracker's ``tracking_valid``.
    """

    id: int
    position: tuple[float, float, float]
    valid: bool


@dataclass
class RigidBodyTracker:
    """Turns successive frames of rigid bodies into base-frame Obstacles messages.

    Args:
        transform: ``T_base_tracker`` (4×4, row-major).
        radius: Default sphere radius, m.
        radius_of: Radius by rigid body id, m.

    Attributes:
        dropped: Bodies left out, by reason (``"not_tracked"``, ``"out_of_range"``).
    """

    transform: Matrix4 = IDENTITY
    radius: float = DEFAULT_RADIUS_M
    radius_of: dict[int, float] = field(default_factory=dict)
    dropped: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not 0.0 <= self.radius <= m.MAX_RADIUS_M:
            raise TrackerConfigError("radius", self.radius, f"0 <= R <= {m.MAX_RADIUS_M} m")
        self._last: dict[int, tuple[float, tuple[float, float, float]]] = {}

    def to_base(self, p: Sequence[float]) -> tuple[float, float, float]:
        """A tracker-frame point in the base frame, m (eq. 24)."""
        T = self.transform
        return tuple(T[i][0] * p[0] + T[i][1] * p[1] + T[i][2] * p[2] + T[i][3] for i in range(3))  # type: ignore[return-value]

    def _drop(self, reason: str) -> None:
        self.dropped[reason] = self.dropped.get(reason, 0) + 1

    def update(self, bodies: Iterable[Body], t_s: float, stamp: float | None = None) -> m.Obstacles:
        """The Obstacles message of one frame taken at tracker time ``t_s`` (s)."""
        obstacles = []
        seen: dict[int, tuple[float, tuple[float, float, float]]] = {}
        for body in bodies:
            if not body.valid:
                self._drop("not_tracked")
                continue
            p = self.to_base(body.position)
            if not all(math.isfinite(x) for x in p) or math.hypot(*p) > m.MAX_POSITION_M:
                self._drop("out_of_range")
                continue
            velocity = None
            last = self._last.get(body.id)
            if last is not None and 0.0 < t_s - last[0] <= MAX_VELOCITY_GAP_S:
                v = tuple((a - b) / (t_s - last[0]) for a, b in zip(p, last[1], strict=True))
                if math.hypot(*v) <= m.MAX_OBSTACLE_SPEED_M_S:
                    velocity = list(v)
            seen[body.id] = (t_s, p)
            if body.id in {o.id for o in obstacles}:
                continue  # a repeated id in one frame: keep the first
            obstacles.append(
                m.Obstacle(
                    id=body.id,
                    position=list(p),
                    radius=self.radius_of.get(body.id, self.radius),
                    velocity=velocity,
                )
            )
        self._last = seen
        return m.Obstacles.new(stamp=stamp, frame="base", obstacles=obstacles[: m.MAX_OBSTACLES])


def bodies_of(frame: Any) -> list[Body]:
    """The rigid bodies of a ``natnet.DataFrame``."""
    return [
        Body(int(rb.id_num), tuple(rb.pos), rb.tracking_valid is not False)  # type: ignore[arg-type]
        for rb in frame.rigid_bodies or ()
    ]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags of ``veer natnet``."""
    parser.add_argument("--server", required=True, help="the Motive (NatNet server) address")
    parser.add_argument("--local-ip", default="127.0.0.1", help="this machine's address")
    parser.add_argument("--command-port", type=int, default=1510, help="NatNet command port")
    parser.add_argument("--data-port", type=int, default=1511, help="NatNet data port")
    parser.add_argument("--multicast", action="store_true", help="multicast instead of unicast")
    parser.add_argument("--multicast-address", default="239.255.42.99")
    parser.add_argument("--transform", type=Path, default=None, help="T_base_tracker file")
    parser.add_argument("--radius", type=float, default=DEFAULT_RADIUS_M, help="radius, m")
    parser.add_argument(
        "--radius-of", action="append", default=None, metavar="ID=R", help="radius of one body"
    )
    parser.add_argument("--rate-limit", type=float, default=None, help="publish at most HZ")
    parser.add_argument("--source", default=DEFAULT_SOURCE, help="obstacle source name")
    parser.add_argument("--connect-timeout", type=float, default=5.0, help="s to reach Motive")
    parser.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    add_session_arguments(parser)


def _check(args: argparse.Namespace) -> str | None:
    if args.rate_limit is not None and not 0.0 < args.rate_limit <= 10_000.0:
        return f"--rate-limit={args.rate_limit!r}: expected 0 < HZ <= 10000"
    if args.duration is not None and not 0.0 < args.duration <= MAX_DURATION_S:
        return f"--duration={args.duration!r}: expected 0 < S <= {MAX_DURATION_S:g}"
    if not 0.0 < args.connect_timeout <= 60.0:
        return f"--connect-timeout={args.connect_timeout!r}: expected 0 < S <= 60"
    return None


def run(args: argparse.Namespace) -> int:
    """Stream rigid bodies as obstacles until SIGINT/SIGTERM or ``--duration``."""
    try:
        from natnet import NatNetClient
    except ImportError:
        log.error("the natnet package is missing: pip install natnet==0.3.0")
        return 1

    from transport.channels import RateLimitedLog, declare_alive
    from transport.session import open_session

    problem = _check(args)
    if problem is not None:
        log.error(problem)
        return 2
    tracker = RigidBodyTracker(
        transform=load_transform(args.transform) if args.transform else IDENTITY,
        radius=args.radius,
        radius_of=parse_radius_of(args.radius_of),
    )
    keys = node_keys(args)
    key = keys.obstacle_source(args.source)
    limiter = RateLimitedLog(log)
    frames: queue.Queue[tuple[float, Any]] = queue.Queue(FRAME_QUEUE)
    overflow = [0]

    def on_frame(frame: Any) -> None:  # runs on the natnet client's thread
        try:
            frames.put_nowait((time.monotonic(), frame))
        except queue.Full:
            overflow[0] += 1

    client = NatNetClient(
        server_ip_address=args.server,
        local_ip_address=args.local_ip,
        multicast_address=args.multicast_address,
        command_port=args.command_port,
        data_port=args.data_port,
        use_multicast=args.multicast,
    )
    client.on_data_frame_received_event.handlers.append(on_frame)
    min_gap = 0.0 if args.rate_limit is None else 1.0 / args.rate_limit
    with stop_on_signals() as stop:
        session = open_session(session_config(args))
        try:
            publisher = session.declare_publisher(key)
            try:
                client.connect(timeout=args.connect_timeout)
            except TimeoutError:
                log.error("no NatNet server answered at %s:%d", args.server, args.command_port)
                return 1
            log.info("connected to %s (NatNet %s)", args.server, client.protocol_version)
            client.run_async()
            # The token is named after the source, so that the controller marks this
            # source's obstacles stale at once when the token goes away.
            token = declare_alive(session, keys, args.source)
            deadline = None if args.duration is None else time.monotonic() + args.duration
            last_put = -math.inf
            try:
                while not stop.is_set():
                    if deadline is not None and time.monotonic() >= deadline:
                        break
                    try:
                        arrival, frame = frames.get(timeout=0.1)
                    except queue.Empty:
                        continue
                    t_s = getattr(frame.suffix, "timestamp", None)
                    msg = tracker.update(bodies_of(frame), arrival if t_s is None else float(t_s))
                    if arrival - last_put >= min_gap:
                        publisher.put(m.encode(msg))
                        last_put = arrival
                    if overflow[0]:
                        limiter.log("overflow", "%d frames dropped (publisher behind)", overflow[0])
            finally:
                token.undeclare()
        finally:
            client.shutdown()
            session.close()
    log.info("stopped; bodies left out: %s", tracker.dropped)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m transport.nodes.natnet_node``: the node without the ``veer`` command."""
    return run_main("veer natnet", __doc__.splitlines()[0], add_arguments, run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
