"""``veer web``: serve the web UI (docs/architecture.md), a Zenoh client of the controller.

Register with ``add_arguments(sub.add_parser("web", ...))`` and dispatch to :func:`run`.
The viser app and the robot model are imported inside :func:`run`, so ``veer --help``
stays fast.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading

from transport.nodes import add_session_arguments, session_config

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``veer web`` options to ``parser``: the page's own and the network options
    every node takes (``transport.nodes.add_session_arguments``: ``--name`` defaulting to
    the robot's, ``--prefix``, ``--listen``, ``--connect`` defaulting to
    :data:`DEFAULT_CONNECT`, ``--zenoh-mode``, ``--zenoh-config``)."""
    parser.add_argument("--robot", default="ur5", help="robot name or directory (ur5, iiwa14)")
    parser.add_argument("--tool", default=None, help="robot tool (default: none, the flange)")
    parser.add_argument("--host", default="127.0.0.1", help="address to serve the page on")
    parser.add_argument("--port", type=int, default=8080, help="port to serve the page on")
    parser.add_argument(
        "--token", default=None, help="access token the page asks for; required off loopback"
    )
    parser.add_argument(
        "--scripted-source", default="scripted", help="obstacle source of the scripted node"
    )
    parser.add_argument(
        "--lite",
        action="store_true",
        help="cheap rendering (no environment map, no shadows) for software WebGL",
    )
    parser.add_argument(
        "--max-runtime-s", type=float, default=None, help="stop after this long (tests)"
    )
    add_session_arguments(parser, connect=DEFAULT_CONNECT)


def _instance_name(args: argparse.Namespace) -> str:
    """``--name``, else the robot's name (the last part of a robot directory)."""
    from pathlib import Path

    return args.name or Path(args.robot).name


def run(args: argparse.Namespace) -> int:
    """Serve the page until SIGINT/SIGTERM (or ``--max-runtime-s``); returns the exit code."""
    from robots.errors import VeerError
    from web.app import WebApp, WebConfig

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        session_cfg = session_config(args)
        cfg = WebConfig(
            robot=args.robot,
            name=_instance_name(args),
            connect=session_cfg.connect,
            host=args.host,
            port=args.port,
            token=args.token,
            prefix=args.prefix,
            tool=args.tool,
            scripted_source=args.scripted_source,
            lite=args.lite,
        )
        app = WebApp(cfg, session_cfg)
    except VeerError as e:
        print(f"veer web: error: {e}", file=sys.stderr)
        return 2
    if not cfg.loopback:
        print(
            f"veer web: WARNING: serving on {cfg.host}, reachable from other machines; "
            "the page can move a robot: it asks for the token before showing controls",
            file=sys.stderr,
        )
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    app.start()
    try:
        print(f"veer web: serving {app.url}", flush=True)
        stop.wait(args.max_runtime_s)
    finally:
        app.stop()
    return 0


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry point (``python -m web.node``) until the CLI registers ``web``."""
    parser = argparse.ArgumentParser(prog="veer web", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
