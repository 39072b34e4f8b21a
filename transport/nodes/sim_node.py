"""``veer sim``: a kinematic arm on the network.

Integrates the newest ``joint_command`` at a fixed rate (:class:`controller.sim.plant.
KinematicPlant`) and publishes ``joint_state`` (q, dq, stamp) every period. Its own watchdog:
no command within ``--command-timeout`` → it decelerates to a stop within the robot's
acceleration limit. ``sim/control`` queries ``{"q": [n]}`` put the arm at a pose, refused
while it moves.
"""

from __future__ import annotations

import argparse
import logging
import time

from transport.nodes import ROBOTS, add_session_arguments, parse_floats

log = logging.getLogger("veer.sim")

#: Joint speed below which the arm counts as still, rad/s.
STILL_RAD_S = 1e-6


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``veer sim``."""
    parser.add_argument("--robot", choices=ROBOTS, required=True, help="the robot")
    parser.add_argument("--rate", type=float, default=500.0, help="state rate, Hz (500)")
    start = parser.add_mutually_exclusive_group()
    start.add_argument("--scenario", default=None, help="start at this scenario's pose")
    start.add_argument(
        "--q0",
        type=lambda s: parse_floats(s, "--q0"),
        default=None,
        help="start pose, comma-separated joint angles in rad",
    )
    parser.add_argument("--lag", type=float, default=0.0, help="actuator time constant, s")
    parser.add_argument("--noise", type=float, default=0.0, help="position noise std, rad")
    parser.add_argument(
        "--command-timeout", type=float, default=0.05, help="watchdog timeout, s (0.05)"
    )
    parser.add_argument(
        "--duration", type=float, default=None, help="exit 0 after this many seconds"
    )
    add_session_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """Run the simulator until SIGINT/SIGTERM (or ``--duration``)."""
    import math

    import numpy as np

    from controller.errors import VeerError
    from controller.sim.plant import KinematicPlant
    from controller.sim.scenario import load_scenario
    from robots import load_robot
    from transport.channels import LatestSubscriber, RateLimitedLog, declare_alive
    from transport.messages import (
        JointState,
        MessageError,
        decode_joint_command,
        decode_json_object,
        encode,
    )
    from transport.nodes import (
        error_reply,
        node_keys,
        ok_reply,
        reply,
        session_config,
        sleep_until,
        stop_event,
    )
    from transport.session import open_session

    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    stop = stop_event()
    ratelog = RateLimitedLog(log)
    if not (args.rate > 0 and args.command_timeout > 0):
        log.error("--rate and --command-timeout must be > 0")
        return 2
    try:
        tool = None
        q0 = None
        if args.scenario is not None:
            sc = load_scenario(args.scenario)
            if sc.robot != args.robot:
                log.error("scenario %s is for robot %s, not %s", sc.name, sc.robot, args.robot)
                return 2
            tool, q0 = sc.tool, sc.q_start_rad
        robot = load_robot(args.robot, tool=tool)
        if q0 is None:
            q0 = robot.q_home_rad if args.q0 is None else np.asarray(args.q0, float)
        if q0.shape != (robot.nq,):
            log.error("--q0: %d joint angles expected, got %d", robot.nq, q0.size)
            return 2
        plant = KinematicPlant(
            q0, robot.q_min_rad, robot.q_max_rad, lag_s=args.lag, noise_rad=args.noise
        )
    except VeerError as e:
        log.error("%s", e)
        return 2
    import zenoh

    n = robot.nq
    a_max = robot.ddq_max_rad_s2
    keys = node_keys(args)
    period = 1.0 / args.rate
    session = open_session(session_config(args))
    token = declare_alive(session, keys, "sim")
    cmd_sub = LatestSubscriber(session, keys.joint_command)
    state_pub = session.declare_publisher(keys.joint_state, express=True)
    control = session.declare_queryable(keys.sim_control, zenoh.handlers.RingChannel(8))
    dq_cmd = np.zeros(n)
    last_cmd = -math.inf
    t_end = math.inf if args.duration is None else time.monotonic() + args.duration
    log.info("sim %s on %s at %.0f Hz", args.robot, keys.root, args.rate)
    next_t = time.monotonic()
    steps = 0
    try:
        while not stop.is_set() and time.monotonic() < t_end:
            polled = cmd_sub.poll()
            now = time.monotonic()
            if polled.sample is not None:
                try:
                    msg = decode_joint_command(polled.sample.payload, n=n)
                    dq_cmd = np.asarray(msg.dq, float)
                    last_cmd = polled.sample.arrival
                except MessageError as e:
                    ratelog.log("command", "refused joint_command: %s", e)
            if now - last_cmd > args.command_timeout:
                # Watchdog: stop within the acceleration limit, direction kept.
                dq = plant.dq
                ratio = float((np.abs(dq) / (a_max * period)).max())
                dq_cmd = np.zeros(n) if ratio <= 1.0 else dq * (1.0 - 1.0 / ratio)
            plant.step(dq_cmd, period)
            state_pub.put(encode(JointState.new(q=plant.measure().tolist(), dq=plant.dq.tolist())))
            steps += 1
            query = control.try_recv()
            if query is not None:
                payload = query.payload.to_bytes() if query.payload is not None else b""
                moving = float(np.abs(plant.dq).max()) > STILL_RAD_S or (
                    now - last_cmd <= args.command_timeout and bool(np.any(dq_cmd))
                )
                try:
                    req = decode_json_object(payload, kind="sim_control") or {}
                    q_new = req.get("q")
                    if set(req) - {"q"} or q_new is None:
                        out = error_reply(
                            "q",
                            None,
                            f'{{"q": [{n} joint angles, rad]}}',
                            'sim/control takes {"q": [...]}',
                        )
                    elif moving:
                        out = error_reply("q", None, "a still arm", "refused: the arm is moving")
                    else:
                        q_arr = np.asarray(q_new, dtype=float)
                        lo, hi = robot.q_min_rad, robot.q_max_rad
                        if q_arr.shape != (n,) or np.any(q_arr < lo) or np.any(q_arr > hi):
                            out = error_reply(
                                "q",
                                q_new,
                                f"{n} joint angles within the limits, rad",
                                "refused q",
                            )
                        else:
                            plant = KinematicPlant(
                                q_arr, lo, hi, lag_s=args.lag, noise_rad=args.noise
                            )
                            out = ok_reply({"q": q_arr.tolist()})
                except (MessageError, TypeError, ValueError) as e:
                    out = error_reply("payload", None, "a JSON object", str(e))
                reply(query, keys.sim_control, out)
            next_t += period
            if next_t < time.monotonic() - period:
                next_t = time.monotonic()  # fell behind: do not burst
            sleep_until(next_t)
        log.info("sim stopped after %d steps", steps)
    finally:
        control.undeclare()
        cmd_sub.close()
        token.undeclare()
        session.close()
    return 0
