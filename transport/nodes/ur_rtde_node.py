"""``veer ur-rtde --host H``: a UR arm on the network through RTDE.

Each period (``--rate`` Hz, paced by the robot's own clock through ``initPeriod``/
``waitPeriod``): read q, dq and the safety state, publish them on ``joint_state`` (``status``
``ok``/``protective_stop``/``emergency_stop``), take the newest ``joint_command`` and apply it
with ``speedJ``. The arm is stopped (``speedStop``) when no valid command arrived for
``--command-timeout`` s, when a command is refused (malformed, wrong length, faster than
``--max-joint-speed``), while the robot reports a stop, and on exit (SIGINT/SIGTERM,
``--duration``, or an error). A stop drops the held command: only a command that arrives
afterwards moves the arm again.

The decision logic is :class:`UrBridge`, which knows nothing of zenoh; :func:`run` wires it to
a session. ``--fake`` runs against :class:`transport.ur_driver.FakeUrDriver` (no robot).
"""

from __future__ import annotations

import argparse
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

from transport import messages as m
from transport.nodes import (
    add_session_arguments,
    node_keys,
    run_main,
    session_config,
    stop_on_signals,
)
from transport.ur_driver import UR_JOINTS, DriverError, UrDriver

log = logging.getLogger(__name__)

NODE_NAME = "ur_rtde"
"""The liveliness token the node holds (``<root>/alive/ur_rtde``)."""
MAX_RATE_HZ = 1000.0
MAX_DURATION_S = 365 * 24 * 3600.0

Action = Literal["speed", "stop", "idle"]


@dataclass(frozen=True)
class BridgeParams:
    """How the bridge drives the arm.

    Attributes:
        period_s: Control period, s (1 / ``--rate``); also speedJ's ``time`` argument.
        acceleration: speedJ acceleration of the leading axis, rad/s² (> 0).
        command_timeout_s: A command older than this (by arrival) stops the arm, s (> 0).
        max_joint_speed: Largest |dq| component accepted in a command, rad/s (> 0).
        n: Number of joints.
    """

    period_s: float = 0.002
    acceleration: float = 1.4
    command_timeout_s: float = 0.05
    max_joint_speed: float = math.pi
    n: int = UR_JOINTS

    def __post_init__(self) -> None:
        for name in ("period_s", "acceleration", "command_timeout_s", "max_joint_speed"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name}={value!r}: expected a finite number > 0")


@dataclass
class UrBridge:
    """The node's decisions, one period at a time, on a :class:`UrDriver`.

    Call :meth:`read_state` (publish what it returns), :meth:`offer` with the newest command
    payload if one arrived, then :meth:`step`.

    Attributes:
        moving: Whether the last call on the arm was a speedJ (not yet stopped).
        rejected: Commands refused, by reason.
        stops: speedStop calls, by reason (``"timeout"``, ``"rejected"``, ``"safety"``,
            ``"refused"``).
    """

    driver: UrDriver
    params: BridgeParams = field(default_factory=BridgeParams)
    moving: bool = False
    rejected: dict[str, int] = field(default_factory=dict)
    stops: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._command: m.JointCommand | None = None
        self._arrival = 0.0
        self._status: str = "ok"

    def read_state(self, stamp: float | None = None) -> m.JointState:
        """The arm's joint state and safety status now (``stamp``: time.time() by default)."""
        self._status = self.driver.safety_status()
        return m.JointState.new(
            stamp=stamp,
            q=self.driver.actual_q(),
            dq=self.driver.actual_qd(),
            status=self._status,  # type: ignore[arg-type]
        )

    def offer(self, payload: bytes, arrival: float) -> bool:
        """A received ``joint_command`` payload (arrival: time.monotonic(), s).

        Returns whether it was accepted; a refused command stops the arm at the next
        :meth:`step`.
        """
        try:
            cmd = m.decode_joint_command(payload, n=self.params.n)
        except m.MessageError as e:
            return self._reject(f"invalid {e.field}")
        if max(abs(v) for v in cmd.dq) > self.params.max_joint_speed:
            return self._reject("too_fast")
        self._command, self._arrival = cmd, arrival
        return True

    def _reject(self, reason: str) -> bool:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        self._command = None
        self._stop("rejected")
        return False

    def _stop(self, reason: str) -> None:
        if self.moving:
            self.driver.speed_stop()
            self.stops[reason] = self.stops.get(reason, 0) + 1
            self.moving = False

    def step(self, now: float) -> Action:
        """Apply the held command, or stop; ``now`` is time.monotonic(), s."""
        if self._status != "ok":
            self._command = None
            self._stop("safety")
            return "stop"
        if self._command is not None and now - self._arrival > self.params.command_timeout_s:
            self._command = None
            self._stop("timeout")
            return "stop"
        if self._command is None:
            return "idle"
        try:
            self.driver.speed_j(self._command.dq, self.params.acceleration, self.params.period_s)
        except DriverError:
            # The robot refused speedJ (e.g. a stop began since read_state): stop and wait
            # for a fresh command.
            self._command = None
            self.moving = True
            self._stop("refused")
            return "stop"
        self.moving = True
        return "speed"

    def shutdown(self) -> None:
        """Stop the arm unconditionally (on exit)."""
        self._command = None
        self.driver.speed_stop()
        self.moving = False


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags of ``veer ur-rtde``."""
    parser.add_argument("--host", help="the robot's address (required unless --fake)")
    parser.add_argument("--rate", type=float, default=500.0, help="RTDE/control rate, Hz (500)")
    parser.add_argument("--acceleration", type=float, default=1.4, help="speedJ rad/s² (1.4)")
    parser.add_argument(
        "--command-timeout", type=float, default=0.05, help="stop without commands for S s (0.05)"
    )
    parser.add_argument(
        "--max-joint-speed", type=float, default=math.pi, help="refuse faster commands, rad/s"
    )
    parser.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    parser.add_argument("--fake", action="store_true", help="simulated arm, no robot needed")
    parser.add_argument(
        "--fake-q0", type=float, nargs=UR_JOINTS, default=None, help="--fake start pose, rad"
    )
    add_session_arguments(parser)


def _make_driver(args: argparse.Namespace, period_s: float) -> UrDriver:
    from transport.ur_driver import FakeUrDriver, RtdeDriver

    if args.fake:
        return FakeUrDriver(args.fake_q0 or (0.0,) * UR_JOINTS, period_s=period_s)
    return RtdeDriver(args.host, args.rate)


def _check(args: argparse.Namespace) -> str | None:
    if not args.fake and not args.host:
        return "--host is required (or --fake)"
    if not 0.0 < args.rate <= MAX_RATE_HZ:
        return f"--rate={args.rate!r}: expected 0 < Hz <= {MAX_RATE_HZ:g}"
    if args.duration is not None and not 0.0 < args.duration <= MAX_DURATION_S:
        return f"--duration={args.duration!r}: expected 0 < S <= {MAX_DURATION_S:g}"
    return None


def run(args: argparse.Namespace) -> int:
    """Bridge the arm until SIGINT/SIGTERM or ``--duration``; the arm is stopped on exit."""
    from transport.channels import LatestSubscriber, RateLimitedLog, declare_alive
    from transport.session import open_session

    problem = _check(args)
    if problem is not None:
        log.error(problem)
        return 2
    try:
        params = BridgeParams(
            period_s=1.0 / args.rate,
            acceleration=args.acceleration,
            command_timeout_s=args.command_timeout,
            max_joint_speed=args.max_joint_speed,
        )
    except ValueError as e:
        log.error("%s", e)
        return 2
    keys = node_keys(args)
    limiter = RateLimitedLog(log)
    with stop_on_signals() as stop:
        driver = _make_driver(args, params.period_s)
        bridge = UrBridge(driver, params)
        try:
            session = open_session(session_config(args))
            try:
                publisher = session.declare_publisher(keys.joint_state)
                with LatestSubscriber(session, keys.joint_command) as sub:
                    token = declare_alive(session, keys, NODE_NAME)
                    deadline = None if args.duration is None else time.monotonic() + args.duration
                    while not stop.is_set():
                        if deadline is not None and time.monotonic() >= deadline:
                            break
                        t = driver.init_period()
                        publisher.put(m.encode(bridge.read_state()))
                        polled = sub.poll()
                        if polled.sample is not None and polled.sample.kind == "put":
                            if not bridge.offer(polled.sample.payload, polled.sample.arrival):
                                limiter.log("rejected", "refused commands: %s", bridge.rejected)
                        if bridge.step(time.monotonic()) == "stop" and bridge.stops:
                            limiter.log("stop", "arm stopped: %s", bridge.stops)
                        driver.wait_period(t)
                    token.undeclare()
            finally:
                session.close()
        finally:
            bridge.shutdown()
            driver.close()
    log.info("stopped; stops %s, refused %s", bridge.stops, bridge.rejected)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m transport.nodes.ur_rtde_node``: the node without the ``veer`` command."""
    return run_main("veer ur-rtde", __doc__.splitlines()[0], add_arguments, run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
