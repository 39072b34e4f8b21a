"""Fixtures for tests that open real zenoh sessions on loopback."""

from __future__ import annotations

import socket
from collections.abc import Callable, Iterator

import pytest
import zenoh


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def port() -> int:
    """A free loopback port for this test."""
    return free_port()


@pytest.fixture
def open_zenoh() -> Iterator[Callable[[zenoh.Config], zenoh.Session]]:
    """Opens zenoh sessions and closes every one of them when the test ends, pass or fail."""
    sessions: list[zenoh.Session] = []

    def _open(config: zenoh.Config) -> zenoh.Session:
        session = zenoh.open(config)
        sessions.append(session)
        return session

    try:
        yield _open
    finally:
        for session in reversed(sessions):
            if not session.is_closed():
                session.close()
