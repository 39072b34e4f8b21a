"""Helpers of the multi-process tests (imported by name: this directory is on sys.path).

Hub: the test's zenoh session that every node joins as a client; Procs: children in their
own process groups; Collector: every message of one key; wait_for: bounded polling.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from transport.channels import FifoSubscriber
from transport.messages import (
    Reply,
    Telemetry,
    decode_joint_command,
    decode_reply,
    decode_telemetry,
)

ROOT = Path(__file__).resolve().parents[2]
TERM_TIMEOUT_S = 5.0


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Hub:
    """The test's zenoh session and the endpoint the nodes connect to."""

    session: zenoh.Session
    endpoint: str

    def client_args(self, name: str = "arm") -> list[str]:
        """Session options of a node that joins this hub."""
        return ["--connect", self.endpoint, "--zenoh-mode", "client", "--name", name]

    def query(self, key: str, payload: Any = None, timeout_s: float = 10.0) -> Reply:
        """One query; its (single) reply decoded."""
        data = None if payload is None else json.dumps(payload).encode()
        replies = list(self.session.get(key, payload=data, timeout=timeout_s))
        if len(replies) != 1:
            raise AssertionError(f"{key}: {len(replies)} replies")
        return decode_reply(replies[0].ok.payload.to_bytes())


class Procs:
    """Starts ``veer`` sub-commands in their own sessions; stops them all at teardown."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, name: str, *args: str, env: dict[str, str] | None = None) -> subprocess.Popen:
        """Start ``veer <args>`` as ``name`` (``env``: extra environment variables)."""
        env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg", **(env or {})}
        out = (self.log_dir / f"{name}.log").open("wb")
        proc = subprocess.Popen(
            [sys.executable, "-m", "controller.cli", *args],
            cwd=ROOT,
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        out.close()
        self.procs[name] = proc
        return proc

    def log(self, name: str) -> str:
        return (self.log_dir / f"{name}.log").read_text(errors="replace")

    def alive(self) -> None:
        """Fail naming a child that exited."""
        for name, proc in self.procs.items():
            if proc.poll() is not None:
                raise AssertionError(f"{name} exited {proc.returncode}:\n{self.log(name)}")

    def stop(self, name: str, timeout_s: float = TERM_TIMEOUT_S) -> int:
        """SIGTERM one child's group and wait for it; its exit status."""
        proc = self.procs[name]
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
        return proc.wait(timeout=timeout_s)

    def close(self) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                try:
                    os.killpg(proc.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + TERM_TIMEOUT_S
        for proc in self.procs.values():
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                proc.wait(timeout=TERM_TIMEOUT_S)


def wait_for(
    pred: Callable[[], Any], timeout_s: float, what: str, check: Callable[[], None] | None = None
) -> Any:
    """Poll ``pred`` until it returns a truthy value (returned) or ``timeout_s`` passes."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = pred()
        if value:
            return value
        if check is not None:
            check()
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


class Collector:
    """Every Telemetry (or JointCommand) of one key, in order, with its arrival time."""

    def __init__(self, session, key: str, kind: str = "telemetry") -> None:
        self.sub = FifoSubscriber(session, key, capacity=8192)
        self.kind = kind
        self.items: list = []
        self.arrivals: list[float] = []

    def update(self) -> list:
        """Take what arrived; returns the new items."""
        new = []
        for rec in self.sub.drain():
            if self.kind == "telemetry":
                new.append(decode_telemetry(rec.payload))
            else:
                new.append(decode_joint_command(rec.payload))
            self.arrivals.append(rec.arrival)
        self.items.extend(new)
        return new

    @property
    def latest(self) -> Telemetry | None:
        self.update()
        return self.items[-1] if self.items else None

    def latest_after(self, seconds: float) -> Telemetry:
        """The newest item that arrives after waiting ``seconds`` (fails if none)."""
        self.clear()
        time.sleep(seconds)
        item = self.latest
        if item is None:
            raise AssertionError(f"nothing on {self.sub.key} within {seconds} s")
        return item

    def clear(self) -> None:
        self.update()
        self.items.clear()
        self.arrivals.clear()

    def close(self) -> None:
        self.sub.close()


def tool_position(t: Telemetry) -> np.ndarray:
    """The tool position of one telemetry sample, (3,) m."""
    return np.asarray(t.tool_pose[:3])
