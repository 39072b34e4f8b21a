"""The flags every node takes (``--name --prefix --listen --connect --zenoh-config``) and the
stop signals, shared by the node runners of this package.

Imports only the standard library and :mod:`transport` (``veer --help`` stays fast).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

from robots.errors import VeerError
from transport.keys import DEFAULT_PREFIX, Keys
from transport.session import SessionConfig

DEFAULT_NAME = "ur5"


def add_session_arguments(
    parser: argparse.ArgumentParser, *, default_name: str = DEFAULT_NAME
) -> None:
    """Add ``--name``, ``--prefix``, ``--listen``, ``--connect`` and ``--zenoh-config``."""
    parser.add_argument("--name", default=default_name, help=f"instance name ({default_name})")
    parser.add_argument("--prefix", default=DEFAULT_PREFIX, help=f"key prefix ({DEFAULT_PREFIX})")
    parser.add_argument(
        "--listen", action="append", default=None, help="zenoh endpoint to listen on (repeatable)"
    )
    parser.add_argument(
        "--connect", action="append", default=None, help="zenoh endpoint to connect to (repeatable)"
    )
    parser.add_argument("--zenoh-config", type=Path, default=None, help="zenoh config file")


def session_config(args: argparse.Namespace, *, mode: str | None = None) -> SessionConfig:
    """The :class:`SessionConfig` the common flags ask for (``mode`` overrides the file's)."""
    return SessionConfig(
        listen=tuple(args.listen or ()),
        connect=tuple(args.connect or ()),
        config_file=args.zenoh_config,
        mode=mode,  # type: ignore[arg-type]
    )


def keys_of(args: argparse.Namespace) -> Keys:
    """The instance's keys from ``--name`` and ``--prefix`` (KeyExprError when malformed)."""
    return Keys(name=args.name, prefix=args.prefix)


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
    import zenoh

    parser = argparse.ArgumentParser(prog=prog, description=description)
    add_arguments(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    try:
        return run(args)
    except (VeerError, zenoh.ZError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 1
