"""A small stand-in for the veer service, for the browser tests: a real Zenoh peer that

* publishes ``telemetry`` and ``joint_state`` at ``--rate`` Hz (the arm sways slowly about
  the first joint while enabled) and ``plan`` after a goal,
* answers ``config`` (empty payload: the flat config; JSON object: validate, apply, reply the
  new config or a refusal naming the field, e.g. ``k_e`` must be in (0, 50]),
* answers ``goal`` (a straight-line plan, refused beyond 1.2 m from the base), ``sim/control``
  (``{"q": [...]}``) and ``obstacles/<source>/control``,
* computes ``min_dist_m`` from the obstacles it receives (capsule regions of the robot),
* answers ``<root>/fake/log`` with every request it received (JSON), so tests can check
  what the page sent.

Run: ``python -m tests.browser.fake_controller --listen tcp/127.0.0.1:PORT --name ur5``.
It stops by itself after ``--max-runtime-s`` (a bound for runaway test processes).
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import threading
import time
from typing import Any

import numpy as np

from robots import load_robot
from transport.channels import FifoSubscriber
from transport.errors import KeyExprError
from transport.keys import Keys
from transport.messages import (
    ErrorInfo,
    JointState,
    MessageError,
    Plan,
    Reply,
    Telemetry,
    decode_goal,
    decode_json_object,
    decode_obstacles,
    encode,
)
from transport.session import SessionConfig, open_session
from web.geometry import region_distances

LAWS = ("dls", "qp", "hqp", "mink")
SOLVERS = ("daqp", "proxqp", "osqp")


class FakeController:
    """The fake service's state and handlers (queryable callbacks run on zenoh threads)."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.keys = Keys(args.name)
        self.robot = load_robot(args.robot)
        self.rate = args.rate
        self.source = args.scripted_source
        self.lock = threading.Lock()
        self.config: dict[str, Any] = {
            "mode": "full",
            "law": "dls",
            "solver": None,
            "enabled": False,
            "scenario": None,
            "k_e": 5.0,
            "r0_m": 0.15,
            "d_safe_m": 0.03,
        }
        self.q = np.array(self.robot.q_home_rad, dtype=float)
        self.plan: Plan | None = None
        self.log: dict[str, Any] = {
            "config": [],
            "goal": [],
            "sim": [],
            "source": [],
            "obstacles": {},
        }
        self.obstacles: dict[str, tuple[float, np.ndarray, np.ndarray]] = {}

    # -------------------------------------------------------------- validation

    def _check(self, changes: dict[str, Any]) -> tuple[str, Any, str] | None:
        """(field, value, valid) of the first bad change, or None."""
        for key, value in changes.items():
            if key == "mode" and value not in ("full", "reduced"):
                return key, value, "full, reduced"
            if key == "law" and value not in LAWS:
                return key, value, ", ".join(LAWS)
            if key == "solver" and value is not None and value not in SOLVERS:
                return key, value, ", ".join(SOLVERS)
            if key == "k_e" and not (_number(value) and 0.0 < value <= 50.0):
                return key, value, "a number in (0, 50] (1/s)"
            if key == "r0_m" and not (_number(value) and 0.0 < value <= 0.5):
                return key, value, "a number in (0, 0.5] (m)"
            if key == "d_safe_m" and not (_number(value) and 0.0 < value <= 0.2):
                return key, value, "a number in (0, 0.2] (m)"
            if key == "enabled" and not isinstance(value, bool):
                return key, value, "true or false"
            if key == "scenario" and not (value is None or isinstance(value, str)):
                return key, value, "a scenario name or null"
            if key not in self.config:
                return key, None, ", ".join(sorted(self.config))
        return None

    def on_config(self, query: Any) -> None:
        raw = b"" if query.payload is None else query.payload.to_bytes()
        try:
            changes = decode_json_object(raw)
        except MessageError as e:
            self._reply(query, Reply.new(ok=False, message=str(e)))
            return
        with self.lock:
            if changes:
                self.log["config"].append(changes)
                bad = self._check(changes)
                if bad is not None:
                    field, value, valid = bad
                    scalar = value if isinstance(value, str | int | float | bool) else None
                    reply = Reply.new(
                        ok=False,
                        error=ErrorInfo(field=field, value=scalar, valid=valid),
                        message=f"invalid {field}={value!r}: expected {valid}",
                    )
                    self._reply(query, reply)
                    return
                self.config.update(changes)
                if "law" in changes and "solver" not in changes:
                    self.config["solver"] = None if changes["law"] == "dls" else "daqp"
            data = dict(self.config)
        self._reply(query, Reply.new(ok=True, data=data))

    def on_goal(self, query: Any) -> None:
        raw = b"" if query.payload is None else query.payload.to_bytes()
        try:
            goal = decode_goal(raw)
        except MessageError as e:
            self._reply(query, Reply.new(ok=False, message=str(e)))
            return
        with self.lock:
            self.log["goal"].append(goal.position)
            self.robot.update(self.q)
            start = np.array(self.robot.T_world_tool()[:3, 3])
        end = np.array(goal.position)
        if np.linalg.norm(end) > 1.2:
            self._reply(
                query,
                Reply.new(
                    ok=False,
                    error=ErrorInfo(field="position", value=None, valid="within 1.2 m of the base"),
                    message="goal out of reach",
                ),
            )
            return
        raw_pts = [(start + s * (end - start)).tolist() for s in np.linspace(0, 1, 10)]
        curve = [(start + s * (end - start)).tolist() for s in np.linspace(0, 1, 40)]
        length = float(np.linalg.norm(end - start))
        plan = Plan.new(
            raw=raw_pts, curve=curve, duration_s=length / 0.08, length_m=length, goal=end.tolist()
        )
        with self.lock:
            self.plan = plan
        self._reply(
            query, Reply.new(ok=True, data={"length_m": length, "duration_s": plan.duration_s})
        )

    def on_sim(self, query: Any) -> None:
        body = decode_json_object(query.payload.to_bytes()) or {}
        with self.lock:
            self.log["sim"].append(body)
            q = body.get("q")
            if isinstance(q, list) and len(q) == self.robot.nq:
                self.q = np.array(q, dtype=float)
        self._reply(query, Reply.new(ok=True, data={"q": self.q.tolist()}))

    def on_source(self, query: Any) -> None:
        body = decode_json_object(query.payload.to_bytes()) or {}
        with self.lock:
            self.log["source"].append(body)
        self._reply(query, Reply.new(ok=True, data=body))

    def on_log(self, query: Any) -> None:
        with self.lock:
            payload = json.dumps(self.log).encode()
        query.reply(str(query.key_expr), payload)

    @staticmethod
    def _reply(query: Any, reply: Reply) -> None:
        query.reply(str(query.key_expr), encode(reply))

    # -------------------------------------------------------------- loop

    def min_distance(self, now: float) -> tuple[float | None, str | None]:
        centres, radii = [], []
        for arrival, c, r in self.obstacles.values():
            if now - arrival < 1.0:
                centres.append(c)
                radii.append(r)
        if not centres:
            return None, None
        a, b = self.robot.region_segments()
        d, _, _ = region_distances(
            np.asarray(a),
            np.asarray(b),
            np.asarray(self.robot.region_radius_m),
            np.array(centres).reshape(-1, 3),
            np.array(radii).reshape(-1),
        )
        k = int(np.argmin(d))
        return float(d[k]), self.robot.region_names[k]

    def run(self, session: Any, max_runtime_s: float, stop: threading.Event) -> None:
        k = self.keys
        decls = [
            session.declare_queryable(k.config, self.on_config),
            session.declare_queryable(k.goal, self.on_goal),
            session.declare_queryable(k.sim_control, self.on_sim),
            session.declare_queryable(k.source_control(self.source), self.on_source),
            session.declare_queryable(f"{k.root}/fake/log", self.on_log),
        ]
        obstacles = FifoSubscriber(session, k.obstacles_wildcard)
        pub_tel = session.declare_publisher(k.telemetry)
        pub_js = session.declare_publisher(k.joint_state)
        pub_plan = session.declare_publisher(k.plan)
        period = 1.0 / self.rate
        t0 = time.monotonic()
        seq = 0
        q0 = self.q.copy()
        while not stop.is_set() and time.monotonic() - t0 < max_runtime_s:
            now = time.monotonic()
            for sample in obstacles.drain():
                try:
                    source = k.source_of(sample.key) or "default"
                    msg = decode_obstacles(sample.payload)
                except (KeyExprError, MessageError):
                    continue
                for o in msg.obstacles:
                    self.obstacles[f"{source}/{o.id}"] = (now, np.array(o.position), o.radius)
                    with self.lock:
                        self.log["obstacles"][f"{source}/{o.id}"] = list(o.position)
            with self.lock:
                cfg = dict(self.config)
                if cfg["enabled"]:
                    dq = np.zeros(self.robot.nq)
                    dq[0] = 0.3 * math.cos(0.8 * (now - t0))
                    self.q = self.q + dq * period
                else:
                    dq = np.zeros(self.robot.nq)
                    q0 = self.q.copy()
                q = self.q.copy()
                plan = self.plan
            self.robot.update(q)
            T = self.robot.T_world_tool()
            d, region = self.min_distance(now)
            tel = Telemetry.new(
                seq=seq,
                mode=cfg["mode"],
                law=cfg["law"],
                solver=cfg["solver"],
                enabled=cfg["enabled"],
                scenario=cfg["scenario"],
                supervisor="ok" if d is None or d > cfg["d_safe_m"] else "too_close",
                min_dist_m=d,
                closest_region=region,
                slack=0.0,
                tick_us=150.0 + 20.0 * math.sin(seq),
                solve_us=0.0 if cfg["law"] == "dls" else 60.0,
                tool_error_m=0.001 * float(np.linalg.norm(q - q0)),
                tool_error_rad=0.0,
                q=q.tolist(),
                dq=dq.tolist(),
                tool_pose=[*T[:3, 3].tolist(), 1.0, 0.0, 0.0, 0.0],
                counters={},
            )
            pub_tel.put(encode(tel))
            pub_js.put(encode(JointState.new(q=q.tolist(), dq=dq.tolist())))
            if plan is not None and seq % self.rate == 0:
                pub_plan.put(encode(plan))
            seq += 1
            stop.wait(max(0.0, period - (time.monotonic() - now)))
        obstacles.close()
        for decl in decls:
            decl.undeclare()


def _number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def main(argv: list[str] | None = None) -> None:
    """Run the fake controller until SIGTERM/SIGINT or ``--max-runtime-s``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--listen", required=True)
    parser.add_argument("--name", default="ur5")
    parser.add_argument("--robot", default="ur5")
    parser.add_argument("--rate", type=int, default=50)
    parser.add_argument("--scripted-source", default="scripted")
    parser.add_argument("--max-runtime-s", type=float, default=300.0)
    args = parser.parse_args(argv)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    fake = FakeController(args)
    session = open_session(SessionConfig(listen=(args.listen,), mode="peer"))
    try:
        print("fake controller ready", flush=True)
        fake.run(session, args.max_runtime_s, stop)
    finally:
        session.close()


if __name__ == "__main__":
    main()
