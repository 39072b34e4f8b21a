"""``veer router``: a Zenoh router (a ``mode: "router"`` session) that client nodes meet at.

Listens on :data:`transport.nodes.DEFAULT_ENDPOINT` unless told otherwise (loopback only:
a listen endpoint off loopback is refused by :class:`transport.session.SessionConfig`), runs
until SIGINT/SIGTERM or ``--duration``.
"""

from __future__ import annotations

import argparse
import logging
import time

from transport.nodes import (
    DEFAULT_ENDPOINT,
    add_session_arguments,
    run_main,
    session_config,
    stop_on_signals,
)

log = logging.getLogger(__name__)

MAX_DURATION_S = 365 * 24 * 3600.0
WAKE_PERIOD_S = 0.2
"""How often the idle loop checks for a stop signal, s."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags of ``veer router`` (``--listen`` defaults to DEFAULT_ENDPOINT)."""
    add_session_arguments(parser, listen=DEFAULT_ENDPOINT)
    parser.add_argument("--duration", type=float, default=None, help="stop after S seconds")


def run(args: argparse.Namespace) -> int:
    """Open the router session and keep it open until a stop signal or ``--duration``."""
    from transport.session import open_session

    duration = args.duration
    if duration is not None and not 0.0 < duration <= MAX_DURATION_S:
        log.error("--duration=%r: expected 0 < S <= %g", duration, MAX_DURATION_S)
        return 2
    if args.zenoh_mode not in (None, "router"):
        log.error("--zenoh-mode=%s: a router runs in mode router only", args.zenoh_mode)
        return 2
    cfg = session_config(args, mode="router")
    deadline = None if duration is None else time.monotonic() + duration
    with stop_on_signals() as stop:
        session = open_session(cfg)
        try:
            log.info("zenoh router listening on %s", ", ".join(cfg.listen) or "(config file)")
            # Ready line for scripts and tests waiting on the router (flushed at once).
            print("router ready", flush=True)
            while not stop.is_set():
                now = time.monotonic()
                if deadline is not None and now >= deadline:
                    break
                remaining = WAKE_PERIOD_S if deadline is None else deadline - now
                stop.wait(min(WAKE_PERIOD_S, remaining))
        finally:
            session.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m transport.nodes.router``: the node without the ``veer`` command."""
    return run_main("veer router", __doc__.splitlines()[0], add_arguments, run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
