"""``veer run``: the whole demo on this machine, as separate processes.

Starts ``veer sim`` (listening on ``--listen``), ``veer controller --enable`` and
``veer obstacles`` (zenoh clients of the simulator's session), each in its own process group;
prints what it started and the keys, then one status line a second from the telemetry.
Ctrl-C / SIGTERM stops everything (SIGTERM, then SIGKILL after a timeout). A child that dies
stops the rest and ``veer run`` exits 1 naming it. ``--duration S``: stop after S s, exit 0.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import socket
import subprocess
import sys
import time

from transport.nodes import ROBOTS, instance_name

#: Scenario of each robot when ``--scenario`` is not given.
DEFAULT_SCENARIO = {"ur5": "paper-test1", "iiwa14": "paper-test5"}
DEFAULT_LISTEN = "tcp/127.0.0.1:7447"
#: How long a child gets between SIGTERM and SIGKILL, s.
TERM_TIMEOUT_S = 5.0
#: How long to wait for the simulator's port to open, s.
START_TIMEOUT_S = 30.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``veer run``."""
    parser.add_argument("--robot", choices=ROBOTS, default="ur5", help="the robot (ur5)")
    parser.add_argument(
        "--scenario", default=None, help="scenario (paper-test1 on ur5, paper-test5 on iiwa14)"
    )
    parser.add_argument("--law", default=None, help="override the scenario's law")
    parser.add_argument("--mode", choices=("full", "reduced"), default=None, help="mode")
    parser.add_argument(
        "--listen", default=DEFAULT_LISTEN, help=f"the simulator's endpoint ({DEFAULT_LISTEN})"
    )
    parser.add_argument("--name", default=None, help="instance name (default: the robot's)")
    parser.add_argument("--duration", type=float, default=None, help="stop after S seconds")


def _host_port(endpoint: str) -> tuple[str, int]:
    address = endpoint.split("/", 1)[1].split("?", 1)[0]
    host, _, port = address.rpartition(":")
    return host.strip("[]"), int(port)


def _wait_port(host: str, port: int, timeout_s: float, proc: subprocess.Popen) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            return False
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return True
        except OSError:
            time.sleep(0.05)
    return False


def _stop_all(children: dict[str, subprocess.Popen]) -> None:
    for proc in children.values():
        if proc.poll() is None:
            try:
                os.killpg(proc.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
    deadline = time.monotonic() + TERM_TIMEOUT_S
    for proc in children.values():
        try:
            proc.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            proc.wait(timeout=TERM_TIMEOUT_S)


def run(args: argparse.Namespace) -> int:
    """Start the three nodes, report once a second, stop them all on exit."""
    import numpy as np

    from transport.channels import FifoSubscriber
    from transport.keys import Keys
    from transport.messages import MessageError, decode_telemetry
    from transport.nodes import stop_event
    from transport.session import SessionConfig, open_session

    stop = stop_event()
    scenario = args.scenario or DEFAULT_SCENARIO[args.robot]
    endpoint = args.listen
    host, port = _host_port(endpoint)
    args.name = instance_name(args)
    keys = Keys(args.name)
    veer = [sys.executable, "-m", "controller.cli"]
    client = ["--connect", endpoint, "--zenoh-mode", "client", "--name", args.name]
    ctl = ["controller", "--robot", args.robot, "--scenario", scenario, "--enable", *client]
    if args.law:
        ctl += ["--law", args.law]
    if args.mode:
        ctl += ["--mode", args.mode]
    commands = {
        "sim": [
            *veer,
            "sim",
            "--robot",
            args.robot,
            "--scenario",
            scenario,
            "--listen",
            endpoint,
            "--name",
            args.name,
        ],
        "controller": [*veer, *ctl],
        "obstacles": [*veer, "obstacles", "--scenario", scenario, *client],
    }
    children: dict[str, subprocess.Popen] = {}
    env = dict(os.environ)
    failed: str | None = None
    try:
        children["sim"] = subprocess.Popen(commands["sim"], start_new_session=True, env=env)
        if not _wait_port(host, port, START_TIMEOUT_S, children["sim"]):
            print(f"veer run: the simulator did not open {endpoint}", file=sys.stderr)
            return 1
        for name in ("controller", "obstacles"):
            children[name] = subprocess.Popen(commands[name], start_new_session=True, env=env)
        for name, cmd in commands.items():
            print(f"started {name} (pid {children[name].pid}): {' '.join(cmd[1:])}")
        print(
            f"keys: {keys.root}/{{joint_state,joint_command,telemetry,config,goal,plan}}, "
            f"{keys.obstacle_source('scripted')}"
        )
        session = open_session(SessionConfig(connect=(endpoint,), mode="client"))
        sub = FifoSubscriber(session, keys.telemetry, capacity=4096)
        ticks: list[float] = []
        last = None
        t_end = math.inf if args.duration is None else time.monotonic() + args.duration
        next_line = time.monotonic() + 1.0
        try:
            while not stop.is_set() and time.monotonic() < t_end:
                for name, proc in children.items():
                    if proc.poll() is not None:
                        failed = f"{name} exited with status {proc.returncode}"
                        break
                if failed:
                    break
                time.sleep(0.05)
                for rec in sub.drain():
                    try:
                        last = decode_telemetry(rec.payload)
                    except MessageError:
                        continue
                    if last.tick_us > 0.0:
                        ticks.append(last.tick_us)
                if time.monotonic() >= next_line:
                    next_line += 1.0
                    if last is None:
                        print("status: waiting for telemetry")
                    else:
                        p99 = float(np.percentile(ticks, 99)) if ticks else 0.0
                        d = "n/a" if last.min_dist_m is None else f"{last.min_dist_m:.3f} m"
                        print(
                            f"status: {last.supervisor} | min distance {d} | tool error "
                            f"{last.tool_error_m * 1e3:.1f} mm | tick p99 {p99:.0f} us",
                            flush=True,
                        )
                    ticks = []
        finally:
            sub.close()
            session.close()
    finally:
        _stop_all(children)
    if failed:
        print(f"veer run: {failed}; stopped the others", file=sys.stderr)
        return 1
    return 0
