"""``veer router``: two client sessions that only know the router exchange a message."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from transport import messages as m
from transport.channels import LatestSubscriber
from transport.keys import Keys
from transport.session import SessionConfig

WORKTREE = Path(__file__).resolve().parents[2]
KEYS = Keys(name="rt")


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def router() -> Iterator[tuple[subprocess.Popen, int]]:
    """A ``veer router`` process on a free loopback port, killed by its group at the end."""
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "transport.nodes.router", "--listen", f"tcp/127.0.0.1:{port}"],
        env=dict(os.environ, PYTHONPATH=str(WORKTREE)),
        cwd=WORKTREE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        line = proc.stdout.readline()  # blocks until ready or exit (EOF)
        assert line.strip() == "router ready", proc.stderr.read()
        yield proc, port
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)


def test_two_clients_talk_through_the_router(router: tuple[subprocess.Popen, int]) -> None:
    proc, port = router
    cfg = SessionConfig(mode="client", connect=(f"tcp/127.0.0.1:{port}",)).to_zenoh_config()
    a = zenoh.open(cfg)
    b = zenoh.open(cfg)
    try:
        with LatestSubscriber(b, KEYS.joint_state) as sub:
            msg = m.JointState.new(q=[0.5] * 6, dq=[0.0] * 6)
            got = None
            deadline = time.monotonic() + 5.0
            while got is None and time.monotonic() < deadline:  # until the route is up
                a.put(KEYS.joint_state, m.encode(msg))
                got = sub.recv(0.1).sample
            assert got is not None
            assert m.decode_joint_state(got.payload).q == [0.5] * 6
    finally:
        a.close()
        b.close()
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(5) == 0


def test_clients_without_the_router_do_not_talk(router: tuple[subprocess.Popen, int]) -> None:
    """The router is what connects them: once it is gone, client sessions cannot open."""
    proc, port = router
    proc.send_signal(signal.SIGINT)
    assert proc.wait(5) == 0
    cfg = SessionConfig(mode="client", connect=(f"tcp/127.0.0.1:{port}",)).to_zenoh_config()
    cfg.insert_json5("connect/timeout_ms", "500")
    with pytest.raises(zenoh.ZError):
        zenoh.open(cfg)


def test_router_refuses_a_listen_endpoint_off_loopback() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "transport.nodes.router", "--listen", "tcp/0.0.0.0:0"],
        env=dict(os.environ, PYTHONPATH=str(WORKTREE)),
        cwd=WORKTREE,
        capture_output=True,
        text=True,
        timeout=20,
        start_new_session=True,
    )
    assert out.returncode != 0
    assert "off loopback" in out.stderr
