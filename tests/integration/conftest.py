"""Fixtures of the multi-process tests: real zenoh on loopback, one free port per test,
every child in its own process group, killed by its group when the test ends (pass or fail).

The test opens the hub session (a peer listening on the test's port); every node connects to
it as a zenoh client, so the hub routes between them and the test sees every key. The
helpers live in ``netharness.py``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import pytest
from netharness import Collector, Hub, Procs, free_port

from transport.session import SessionConfig, open_session


def _hub() -> Iterator[Hub]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = open_session(SessionConfig(listen=(endpoint,)))
    try:
        yield Hub(session, endpoint)
    finally:
        session.close()


def _procs(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Procs]:
    procs = Procs(tmp_path_factory.mktemp("logs"))
    try:
        yield procs
    finally:
        procs.close()


@pytest.fixture
def hub() -> Iterator[Hub]:
    """A hub session on this test's own free port."""
    yield from _hub()


@pytest.fixture
def procs(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Procs]:
    """Child processes of this test, killed by process group at teardown."""
    yield from _procs(tmp_path_factory)


@pytest.fixture(scope="module")
def module_hub() -> Iterator[Hub]:
    """A hub shared by the tests of one module."""
    yield from _hub()


@pytest.fixture(scope="module")
def module_procs(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Procs]:
    """Child processes shared by the tests of one module."""
    yield from _procs(tmp_path_factory)


@pytest.fixture
def collect(hub: Hub) -> Iterator[Callable[..., Collector]]:
    """``collect(key, kind="telemetry"|"command")``: a Collector on the hub, closed at the end."""
    made: list[Collector] = []

    def make(key: str, kind: str = "telemetry") -> Collector:
        c = Collector(hub.session, key, kind)
        made.append(c)
        return c

    try:
        yield make
    finally:
        for c in made:
            c.close()
