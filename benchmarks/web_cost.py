"""What the web page costs the controller: tick time and end-to-end latency, page closed vs
open (a script, not a test).

This process is the hub (a zenoh peer listening on a free loopback port) and the robot: it
publishes joint states at 500 Hz, integrating the last command it received (a kinematic
plant), and measures each command's latency as its arrival time minus the ``state_stamp`` it
answers (one clock: the same machine). ``veer controller --enable`` and ``veer obstacles``
(paper-test1, the scripted hand) run as zenoh clients of it. Phases, each ``--seconds`` long:

1. ``no web``: controller and obstacles only;
2. ``web, no page``: ``veer web`` running (a client of the hub), no browser;
3. ``web, N pages``: N headless Chromium pages on that app (``--pages``, default 2).

Prints per phase: the controller's tick p50/p99 (telemetry ``tick_us``) and the end-to-end
latency p50/p99/max, the commands received and the states it took. Usage::

    PYTHONPATH=. python benchmarks/web_cost.py --seconds 20 --pages 2 [--lite]
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RATE_HZ = 500.0
CHROMIUM = os.environ.get("VEER_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--use-gl=swiftshader", "--enable-unsafe-swiftshader"]


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Robot(threading.Thread):
    """Publishes joint states at RATE_HZ and integrates the latest command."""

    def __init__(self, session, keys, q0: np.ndarray) -> None:
        super().__init__(daemon=True, name="robot")
        self.pub = session.declare_publisher(keys.joint_state)
        # A callback subscriber: the arrival is stamped when zenoh delivers the sample.
        self.cmd = session.declare_subscriber(keys.joint_command, self._on_command)
        self.q = np.array(q0, dtype=float)
        self.dq = np.zeros_like(self.q)
        self.stop = threading.Event()
        self.latency: list[float] = []
        self.states = 0
        self.lock = threading.Lock()

    def _on_command(self, sample) -> None:
        from transport.messages import MessageError, decode_joint_command

        now = time.time()
        try:
            msg = decode_joint_command(sample.payload.to_bytes())
        except MessageError:
            return
        with self.lock:
            self.dq = np.asarray(msg.dq)
            self.latency.append(now - msg.state_stamp)

    def run(self) -> None:
        from transport.messages import JointState, encode

        period = 1.0 / RATE_HZ
        next_t = time.monotonic()
        while not self.stop.is_set():
            with self.lock:
                dq = self.dq
            self.q = self.q + dq * period
            self.pub.put(encode(JointState.new(q=self.q.tolist(), dq=dq.tolist())))
            self.states += 1
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.1:
                next_t = time.monotonic()

    def take(self) -> list[float]:
        with self.lock:
            out, self.latency = self.latency, []
        return out


def _start(name: str, args: list[str], log_dir: Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = (log_dir / f"{name}.log").open("wb")
    return subprocess.Popen(
        [sys.executable, "-m", "controller.cli", *args],
        cwd=ROOT,
        env=env,
        stdout=out,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=5.0)


def _phase(name: str, seconds: float, robot: Robot, tel_sub) -> dict[str, float]:
    from transport.messages import MessageError, decode_telemetry

    robot.take()
    tel_sub.drain()
    s0 = robot.states
    time.sleep(seconds)
    lat = np.array(robot.take()) * 1e3
    ticks = []
    for rec in tel_sub.drain():
        try:
            t = decode_telemetry(rec.payload)
        except MessageError:
            continue
        if t.tick_us > 0:
            ticks.append(t.tick_us)
    tk = np.array(ticks) if ticks else np.zeros(1)
    row = {
        "tick_p50_us": float(np.percentile(tk, 50)),
        "tick_p99_us": float(np.percentile(tk, 99)),
        "e2e_p50_ms": float(np.percentile(lat, 50)) if lat.size else float("nan"),
        "e2e_p99_ms": float(np.percentile(lat, 99)) if lat.size else float("nan"),
        "e2e_max_ms": float(lat.max()) if lat.size else float("nan"),
        "commands": float(lat.size),
        "states": float(robot.states - s0),
    }
    print(
        f"{name:14s} tick p50 {row['tick_p50_us']:6.0f} us p99 {row['tick_p99_us']:6.0f} us | "
        f"e2e p50 {row['e2e_p50_ms']:5.2f} ms p99 {row['e2e_p99_ms']:6.2f} ms "
        f"max {row['e2e_max_ms']:6.1f} ms | {row['commands']:.0f} commands / "
        f"{row['states']:.0f} states",
        flush=True,
    )
    return row


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="length of each phase, s")
    parser.add_argument("--pages", type=int, default=2, help="browser pages in phase 3")
    parser.add_argument("--lite", action="store_true", help="the page's lite rendering")
    args = parser.parse_args(argv)

    from controller.sim.scenario import load_scenario
    from transport.channels import FifoSubscriber
    from transport.keys import Keys
    from transport.session import SessionConfig, open_session

    log_dir = ROOT / "out" / "web_cost"
    log_dir.mkdir(parents=True, exist_ok=True)
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    session = open_session(SessionConfig(listen=(endpoint,)))
    keys = Keys("ur5")
    client = ["--connect", endpoint, "--zenoh-mode", "client", "--name", "ur5"]
    sc = load_scenario("paper-test1")
    robot = Robot(session, keys, sc.q_start_rad)
    tel_sub = FifoSubscriber(session, keys.telemetry, capacity=65536)
    procs: list[subprocess.Popen] = []
    try:
        robot.start()
        ctl = ["controller", "--robot", "ur5", "--scenario", "paper-test1", "--enable"]
        procs.append(_start("controller", [*ctl, *client], log_dir))
        obstacles = ["obstacles", "--scenario", "paper-test1", *client]
        procs.append(_start("obstacles", obstacles, log_dir))
        deadline = time.monotonic() + 60.0
        while not robot.latency and time.monotonic() < deadline:
            time.sleep(0.1)
        if not robot.latency:
            print("no command within 60 s; see out/web_cost/*.log", file=sys.stderr)
            return 1
        time.sleep(2.0)  # past the first ticks (law setup, numba caches)
        print(f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}")
        _phase("no web", args.seconds, robot, tel_sub)
        port = _free_port()
        web = ["web", *client, "--robot", "ur5", "--port", str(port)]
        procs.append(_start("web", web + (["--lite"] if args.lite else []), log_dir))
        time.sleep(8.0)  # the app loads the meshes and connects
        _phase("web, no page", args.seconds, robot, tel_sub)
        from playwright.sync_api import sync_playwright

        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
            pages = [browser.new_page(viewport={"width": 1400, "height": 850})]
            pages += [
                browser.new_page(viewport={"width": 1400, "height": 850})
                for _ in range(args.pages - 1)
            ]
            for page in pages:
                page.goto(f"http://127.0.0.1:{port}/")
            for page in pages:
                page.get_by_role("button", name="Start").wait_for(timeout=60_000)
            time.sleep(2.0)
            _phase(f"web, {args.pages} pages", args.seconds, robot, tel_sub)
            browser.close()
        print(f"load average {os.getloadavg()[0]:.1f}")
    finally:
        robot.stop.set()
        robot.join(timeout=2.0)
        robot.cmd.undeclare()
        _stop(procs)
        tel_sub.close()
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
