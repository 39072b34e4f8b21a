"""The node runners behind ``veer <node>`` and what they share.

Convention: every node module in :data:`NODES` defines

- ``add_arguments(parser: argparse.ArgumentParser) -> None``: its command-line options;
- ``run(args: argparse.Namespace) -> int``: the node itself, returning the exit status.

A node module imports only the standard library and the light parts of ``transport`` at
its top; the heavy modules (zenoh, the controller, the robot models, mujoco) are imported
inside ``run()``, so ``veer --help`` stays fast. ``controller/cli.py`` builds one
sub-command per entry of :data:`NODES` and dispatches to ``run``.

This module imports no zenoh either; the helpers that need it import it when called.
"""

from __future__ import annotations

import argparse
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

from transport.keys import DEFAULT_PREFIX

#: Sub-command → module path of its node runner.
NODES: dict[str, str] = {
    "controller": "transport.nodes.controller_node",
    "sim": "transport.nodes.sim_node",
    "obstacles": "transport.nodes.obstacles_node",
    "run": "transport.nodes.run",
    "record": "transport.nodes.record",
    "plot": "transport.nodes.plot",
    "natnet": "transport.nodes.natnet_node",
    "ur-rtde": "transport.nodes.ur_rtde_node",
    "router": "transport.nodes.router",
}

#: Instance name of a node without ``--robot`` when ``--name`` is not given (with a robot,
#: the default name is the robot's).
DEFAULT_NAME = "ur5"
#: Where a hub listens by default (the value of ``transport.session.DEFAULT_ENDPOINT``,
#: repeated here so that parsing options imports no zenoh).
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
#: Robot of a node when ``--robot`` is not given.
ROBOTS = ("ur5", "iiwa14")


def add_session_arguments(
    parser: argparse.ArgumentParser, *, listen: str | None = None, connect: str | None = None
) -> None:
    """The network options every node takes, the same flags everywhere.

    ``--name`` (instance name; default the robot's name when the node has ``--robot``, else
    :data:`DEFAULT_NAME`), ``--prefix``, ``--listen`` and ``--connect`` (repeatable),
    ``--zenoh-mode`` and ``--zenoh-config``.

    Args:
        parser: The node's sub-parser.
        listen, connect: Defaults of ``--listen`` / ``--connect`` (one endpoint, or None),
            used when neither the flag nor ``--zenoh-config`` is given.
    """
    g = parser.add_argument_group("network")
    g.add_argument(
        "--name",
        default=None,
        help=f"instance name (default: the robot's name, else {DEFAULT_NAME})",
    )
    g.add_argument(
        "--prefix", default=DEFAULT_PREFIX, help=f"key prefix (default {DEFAULT_PREFIX})"
    )
    g.add_argument(
        "--listen",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help=f"zenoh endpoint to listen on, loopback only, repeatable (default {listen or 'none'})",
    )
    g.add_argument(
        "--connect",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help=f"zenoh endpoint to connect to, repeatable (default {connect or 'none'})",
    )
    g.add_argument(
        "--zenoh-mode",
        choices=("peer", "client", "router"),
        default=None,
        help="zenoh session mode (default peer; client needs --connect)",
    )
    g.add_argument("--zenoh-config", default=None, metavar="FILE", help="a zenoh config file")
    parser.set_defaults(_listen_default=listen, _connect_default=connect)


def session_config(args: argparse.Namespace, *, mode: str | None = None) -> Any:
    """The :class:`transport.session.SessionConfig` of the parsed session options.

    Args:
        args: Parsed options of :func:`add_session_arguments`.
        mode: The mode when ``--zenoh-mode`` is not given (None: the file's, else peer).
    """
    from pathlib import Path

    from transport.session import SessionConfig

    file = getattr(args, "zenoh_config", None)
    listen, connect = args.listen, args.connect
    if file is None:
        listen = listen if listen is not None else _one(getattr(args, "_listen_default", None))
        connect = connect if connect is not None else _one(getattr(args, "_connect_default", None))
    return SessionConfig(
        listen=tuple(listen or ()),
        connect=tuple(connect or ()),
        config_file=None if file is None else Path(file),
        mode=getattr(args, "zenoh_mode", None) or mode,
    )


def _one(value: str | None) -> list[str]:
    return [] if value is None else [value]


def node_keys(args: argparse.Namespace) -> Any:
    """The :class:`transport.keys.Keys` of ``--name`` and ``--prefix``.

    Raises:
        KeyExprError: A malformed name or prefix.
    """
    from transport.keys import Keys

    return Keys(instance_name(args), args.prefix)


def instance_name(args: argparse.Namespace) -> str:
    """``--name``, else the robot's name (``--robot``), else :data:`DEFAULT_NAME`."""
    return args.name or getattr(args, "robot", None) or DEFAULT_NAME


def stop_event() -> threading.Event:
    """An event set by SIGINT or SIGTERM (handlers installed on the main thread)."""
    event = threading.Event()

    def _handler(signum: int, frame: object) -> None:
        event.set()

    signal.signal(signal.SIGINT, _handler)
    signal.signal(signal.SIGTERM, _handler)
    return event


@contextmanager
def stop_on_signals() -> Iterator[threading.Event]:
    """An event set by SIGINT or SIGTERM while the block runs; the old handlers come back after.

    Must be entered from the main thread (Python delivers signals there only).
    """
    stop = threading.Event()

    def _handler(signum: int, frame: object) -> None:
        stop.set()

    old = {s: signal.signal(s, _handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def run_main(
    prog: str,
    description: str,
    add_arguments: Callable[[argparse.ArgumentParser], None],
    run: Callable[[argparse.Namespace], int],
    argv: Sequence[str] | None = None,
) -> int:
    """Parse ``argv`` and run a node outside the ``veer`` command (``python -m ...``).

    A VeerError (bad endpoint, bad file, ...) or a zenoh error is printed on one line and
    gives exit status 1.
    """
    import logging
    import sys

    import zenoh

    from robots.errors import VeerError

    parser = argparse.ArgumentParser(prog=prog, description=description)
    add_arguments(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    try:
        return run(args)
    except (VeerError, zenoh.ZError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 1


def parse_floats(text: str, field: str) -> list[float]:
    """``"a,b,c"`` as floats, else argparse.ArgumentTypeError naming ``field``."""
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{field}: expected comma-separated numbers") from None


def sleep_until(deadline: float) -> None:
    """Sleep until ``time.monotonic()`` reaches ``deadline`` (at most 1 s)."""
    remaining = deadline - time.monotonic()
    if remaining > 0.0:
        time.sleep(min(remaining, 1.0))


def reply(query: Any, key: str, payload: bytes) -> None:
    """Answer ``query`` on ``key`` with ``payload`` and finish it."""
    try:
        query.reply(key, payload)
    finally:
        query.drop()


def error_reply(field: str, value: Any, valid: str, message: str) -> bytes:
    """The encoded refusal Reply naming ``field``."""
    import json

    from transport.messages import ErrorInfo, Reply, encode

    scalar = value if isinstance(value, str | int | float | bool) or value is None else None
    if scalar is None and value is not None:
        scalar = json.dumps(value, default=str)
    if isinstance(scalar, str) and len(scalar) > 1000:
        scalar = scalar[:1000]
    return encode(
        Reply.new(
            ok=False,
            error=ErrorInfo(field=str(field)[:1000], value=scalar, valid=str(valid)[:1000]),
            message=message[:1000],
        )
    )


def ok_reply(data: dict[str, Any]) -> bytes:
    """The encoded success Reply carrying ``data``."""
    from transport.messages import Reply, encode

    return encode(Reply.new(ok=True, data=data))


__all__ = [
    "DEFAULT_ENDPOINT",
    "DEFAULT_NAME",
    "NODES",
    "ROBOTS",
    "add_session_arguments",
    "error_reply",
    "instance_name",
    "node_keys",
    "ok_reply",
    "parse_floats",
    "reply",
    "run_main",
    "session_config",
    "sleep_until",
    "stop_event",
    "stop_on_signals",
]
