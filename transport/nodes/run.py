"""``veer run``: the whole demo on this machine, as separate processes.

Starts ``veer sim`` (listening on ``--listen``), ``veer controller --enable``,
``veer obstacles`` and ``veer web`` (the page, on ``http://127.0.0.1:8080`` unless
``--web-host/--web-port``; ``--no-web`` leaves it out), the last three zenoh clients of the
simulator's session, each in its own process group; prints what it started, the keys and the
page's address, then one status line a second from the telemetry. Serving the page off
loopback needs ``--web-token`` (the page can move a robot) and prints a warning.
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

from transport.nodes import DEFAULT_ENDPOINT, ROBOTS, add_session_arguments, instance_name

#: Scenario of each robot when ``--scenario`` is not given.
DEFAULT_SCENARIO = {"ur5": "paper-test1", "iiwa14": "paper-test5"}
DEFAULT_LISTEN = DEFAULT_ENDPOINT
#: How long a child gets between SIGTERM and SIGKILL, s.
TERM_TIMEOUT_S = 5.0
#: How long to wait for the simulator's port to open, s.
START_TIMEOUT_S = 30.0
DEFAULT_WEB_HOST = "127.0.0.1"
DEFAULT_WEB_PORT = 8080
#: Shortest web token accepted (as ``web.app.WebConfig``).
MIN_TOKEN_CHARS = 8


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``veer run``."""
    parser.add_argument("--robot", choices=ROBOTS, default="ur5", help="the robot (ur5)")
    parser.add_argument(
        "--scenario", default=None, help="scenario (paper-test1 on ur5, paper-test5 on iiwa14)"
    )
    parser.add_argument("--law", default=None, help="override the scenario's law")
    parser.add_argument("--mode", choices=("full", "reduced"), default=None, help="mode")
    parser.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    # The simulator's session takes these (it is the hub: it listens, the other nodes
    # connect to its first --listen endpoint as clients).
    add_session_arguments(parser, listen=DEFAULT_LISTEN)
    web = parser.add_argument_group("web page")
    web.add_argument("--no-web", action="store_true", help="do not start the web page")
    web.add_argument(
        "--web-host",
        default=DEFAULT_WEB_HOST,
        help=f"address to serve the page on ({DEFAULT_WEB_HOST}; off loopback needs --web-token)",
    )
    web.add_argument(
        "--web-port", type=int, default=DEFAULT_WEB_PORT, help=f"page port ({DEFAULT_WEB_PORT})"
    )
    web.add_argument(
        "--web-token",
        default=None,
        help=f"access token the page asks for (at least {MIN_TOKEN_CHARS} characters)",
    )
    web.add_argument(
        "--web-lite",
        action="store_true",
        help="cheap page rendering (no environment map, no shadows) for software WebGL",
    )


def web_url(host: str, port: int) -> str:
    """``http://host:port/`` of the page (IPv6 hosts in brackets)."""
    shown = f"[{host}]" if ":" in host else host
    return f"http://{shown}:{port}/"


def web_on_loopback(args: argparse.Namespace) -> bool:
    """Whether ``--web-host`` only reaches this machine (a malformed host counts as not)."""
    from transport.errors import EndpointError
    from transport.session import is_loopback_endpoint

    host = f"[{args.web_host}]" if ":" in args.web_host else args.web_host
    try:
        return is_loopback_endpoint(f"tcp/{host}:{args.web_port}")
    except EndpointError:
        return False


def check_web_options(args: argparse.Namespace) -> str | None:
    """Why the web options are refused (a message naming the option), or None.

    Off loopback the page is reachable from other machines and can move a robot: it needs
    ``--web-token``.
    """
    if not 0 <= args.web_port <= 65535:
        return f"--web-port={args.web_port}: expected 0..65535"
    token = args.web_token
    if token is not None and len(token) < MIN_TOKEN_CHARS:
        return f"--web-token: expected at least {MIN_TOKEN_CHARS} characters"
    if token is None and not web_on_loopback(args):
        return (
            f"--web-host={args.web_host} is not loopback: serving the page there needs "
            "--web-token (the page can move a robot)"
        )
    return None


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

    if not args.no_web:
        problem = check_web_options(args)
        if problem is not None:
            print(f"veer run: error: {problem}", file=sys.stderr)
            return 2
    if args.zenoh_mode == "client":
        print("veer run: error: --zenoh-mode client: the simulator listens (peer or router)")
        return 2
    stop = stop_event()
    scenario = args.scenario or DEFAULT_SCENARIO[args.robot]
    listen = args.listen or [DEFAULT_LISTEN]
    endpoint = listen[0]
    host, port = _host_port(endpoint)
    args.name = instance_name(args)
    keys = Keys(args.name, args.prefix)
    veer = [sys.executable, "-m", "controller.cli"]
    names = ["--name", args.name, "--prefix", args.prefix]
    client = ["--connect", endpoint, "--zenoh-mode", "client", *names]
    hub = [x for e in listen for x in ("--listen", e)]
    hub += [x for e in args.connect or () for x in ("--connect", e)]
    if args.zenoh_mode is not None:
        hub += ["--zenoh-mode", args.zenoh_mode]
    if args.zenoh_config is not None:
        hub += ["--zenoh-config", args.zenoh_config]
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
            *hub,
            *names,
        ],
        "controller": [*veer, *ctl],
        "obstacles": [*veer, "obstacles", "--scenario", scenario, *client],
    }
    if not args.no_web:
        web = [*veer, "web", "--connect", endpoint, "--zenoh-mode", "client"]
        web += [*names, "--robot", args.robot]
        web += ["--host", args.web_host, "--port", str(args.web_port)]
        if args.web_token is not None:
            web += ["--token", args.web_token]
        if args.web_lite:
            web.append("--lite")
        commands["web"] = web
    children: dict[str, subprocess.Popen] = {}
    env = dict(os.environ)
    failed: str | None = None
    try:
        children["sim"] = subprocess.Popen(commands["sim"], start_new_session=True, env=env)
        if not _wait_port(host, port, START_TIMEOUT_S, children["sim"]):
            print(f"veer run: the simulator did not open {endpoint}", file=sys.stderr)
            return 1
        for name in commands:
            if name != "sim":
                children[name] = subprocess.Popen(commands[name], start_new_session=True, env=env)
        for name, cmd in commands.items():
            shown = ["<token>" if c == args.web_token else c for c in cmd[1:]]
            print(f"started {name} (pid {children[name].pid}): {' '.join(shown)}")
        print(
            f"keys: {keys.root}/{{joint_state,joint_command,telemetry,config,goal,plan}}, "
            f"{keys.obstacle_source('scripted')}"
        )
        if "web" in commands:
            if not web_on_loopback(args):
                print(
                    f"veer run: WARNING: the page on {args.web_host} is reachable from other "
                    "machines and can move the robot; it asks for the token first",
                    file=sys.stderr,
                )
            print(f"web page: {web_url(args.web_host, args.web_port)}", flush=True)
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
