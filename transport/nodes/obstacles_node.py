"""``veer obstacles``: a scenario's scripted obstacle motions as an obstacle source.

Publishes the scripted obstacles of the scenario (the moving ones; the static obstacles of
the planner are part of the controller's own world) on ``obstacles/<source>`` at a fixed
rate, frame ``base``, with their velocities; an empty list when there are none. The script
time runs from the node's start. Queries on ``obstacles/<source>/control``:
``{"scenario": NAME}`` (load another, time restarts), ``{"paused": bool}``,
``{"restart": true}``.
"""

from __future__ import annotations

import argparse
import logging
import time

from transport.nodes import add_session_arguments

log = logging.getLogger("veer.obstacles")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``veer obstacles``."""
    parser.add_argument("--scenario", required=True, help="a shipped scenario or a .toml path")
    parser.add_argument("--rate", type=float, default=120.0, help="publish rate, Hz (120)")
    parser.add_argument("--source", default="scripted", help="source name (default scripted)")
    parser.add_argument(
        "--duration", type=float, default=None, help="exit 0 after this many seconds"
    )
    add_session_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """Run the obstacle source until SIGINT/SIGTERM (or ``--duration``)."""
    import math

    import zenoh

    from controller.errors import ConfigError
    from controller.sim.motions import obstacles_at
    from controller.sim.scenario import load_scenario
    from transport.channels import declare_alive
    from transport.keys import check_chunk
    from transport.messages import MessageError, Obstacle, Obstacles, decode_json_object, encode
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
    if not args.rate > 0:
        log.error("--rate must be > 0")
        return 2
    try:
        check_chunk("source", args.source)
        scenario = load_scenario(args.scenario)
    except (ConfigError, ValueError) as e:
        log.error("%s", e)
        return 2
    keys = node_keys(args)
    session = open_session(session_config(args))
    token = declare_alive(session, keys, args.source)
    pub = session.declare_publisher(keys.obstacle_source(args.source))
    control_key = keys.source_control(args.source)
    control = session.declare_queryable(control_key, zenoh.handlers.RingChannel(8))
    period = 1.0 / args.rate
    t0 = time.monotonic()
    paused_at: float | None = None
    t_end = math.inf if args.duration is None else t0 + args.duration
    next_t = t0
    log.info("obstacles %s of %s on %s", scenario.name, args.source, keys.root)
    try:
        while not stop.is_set() and time.monotonic() < t_end:
            now = time.monotonic()
            t = (paused_at if paused_at is not None else now) - t0
            obs = obstacles_at(scenario.obstacles, t)
            vel = obs.velocity_m_s if paused_at is None else 0.0 * obs.velocity_m_s
            items = [
                Obstacle(
                    id=ob.id,
                    position=obs.position_m[k].tolist(),
                    radius=float(obs.radius_m[k]),
                    velocity=vel[k].tolist(),
                )
                for k, ob in enumerate(scenario.obstacles)
            ]
            pub.put(encode(Obstacles.new(frame="base", obstacles=items)))
            query = control.try_recv()
            if query is not None:
                payload = query.payload.to_bytes() if query.payload is not None else b""
                try:
                    req = decode_json_object(payload, kind="source_control") or {}
                    unknown = set(req) - {"scenario", "paused", "restart"}
                    if unknown:
                        raise ConfigError(sorted(unknown)[0], None, "scenario, paused, restart")
                    if "scenario" in req:
                        scenario = load_scenario(str(req["scenario"]))
                        t0, paused_at = time.monotonic(), None
                    if "paused" in req:
                        if not isinstance(req["paused"], bool):
                            raise ConfigError("paused", req["paused"], "true or false")
                        now = time.monotonic()
                        if req["paused"] and paused_at is None:
                            paused_at = now
                        elif not req["paused"] and paused_at is not None:
                            t0 += now - paused_at
                            paused_at = None
                    if req.get("restart") is True:
                        t0 = time.monotonic()
                        paused_at = paused_at and t0
                    out = ok_reply({"scenario": scenario.name, "paused": paused_at is not None})
                except ConfigError as e:
                    out = error_reply(e.field, e.value, e.valid, str(e))
                except MessageError as e:
                    out = error_reply(e.field, None, e.reason, str(e))
                reply(query, control_key, out)
            next_t += period
            if next_t < time.monotonic() - period:
                next_t = time.monotonic()
            sleep_until(next_t)
    finally:
        control.undeclare()
        token.undeclare()
        session.close()
    return 0
