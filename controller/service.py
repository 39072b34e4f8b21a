"""The networked control service without the network (docs/architecture.md §2, §7).

:class:`ControlService` wraps the one control tick (:class:`controller.tick.Controller`) with
what a long-running controller needs around it: a world model of obstacles per source with
their arrival times, the reference (a plan from the first joint state, back and forth
between start and goal; goal requests; servo twists), the configuration as a flat dict
validated whole, and a telemetry dict per tick. It never touches zenoh: the node runner
(``transport/nodes/controller_node.py``) decodes the messages, stamps their arrival with
``time.monotonic()`` and hands them over; a test does the same in lockstep.

Threads: :meth:`on_joint_state`, :meth:`on_obstacles`, :meth:`on_servo`,
:meth:`on_liveliness`, :meth:`idle_telemetry` run on the control thread. :meth:`apply_config`
and :meth:`request_goal` may run on another thread (they may take milliseconds: a law that
needs setup is built there, plans are made on the service's planning thread) and take effect
at a tick boundary (``Controller.submit`` / ``Controller.set_reference``).

Configuration ranges (:data:`CONFIG_RANGES`; the ordering d_s < d_crit < r0 <= r_max is
checked by :class:`controller.params.ControlParams`):

=================== =========== ======
key                 range       unit
=================== =========== ======
k_e                 (0, 50]     1/s
k_o                 (0, 50]     1/s
k_p                 [0, 10]     1/s
v_rep_m_s           (0, 2]      m/s
d_safe_m            [0, 0.2]    m
d_crit_m            (0, 0.5]    m
r0_m                (0, 1]      m
r_max_m             (0, 2]      m
t_react_s           [0, 2]      s
xi_m_s              (0, 2]      m/s
gamma               (0, 1]      1
max_damper_rows     [1, 64]     1
obstacle_timeout_s  (0, 1]      s
servo_timeout_s     (0, 1]      s
=================== =========== ======
"""

from __future__ import annotations

import concurrent.futures
import functools
import json
import math
import threading
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from controller.errors import ConfigError, PlanningError, VeerError
from controller.laws import warm_laws
from controller.params import check_mode
from controller.planning.apf import ApfParams, StaticObstacle
from controller.planning.reference import ConstantPoseReference, Plan, plan
from controller.realtime import normal_thread
from controller.sim.scenario import PLAN_MARGIN_M, Scenario, load_scenario, scenario_names
from controller.supervisor import (
    LAW_FAILURE,
    NON_FINITE,
    PROTECTIVE_STOP,
    STALE_OBSTACLES,
)
from controller.tick import Controller, ControllerConfig, TickInput, TickOutput, config_summary
from robots import RobotModel, load_robot
from tasks.obstacles import ObstacleSet
from tasks.reference_sample import ReferenceSample
from transport.messages import TELEMETRY_COUNTERS, GoalRequest, Obstacles, Servo

#: Supervisor states reported in telemetry.
OK = "OK"
STALE_STATE = "STALE_STATE"
NO_OBSTACLE_SOURCE = "NO_OBSTACLE_SOURCE"
DISABLED = "DISABLED"
STATES = (OK, STALE_OBSTACLES, STALE_STATE, PROTECTIVE_STOP, LAW_FAILURE, NO_OBSTACLE_SOURCE)

#: The obstacle source that is a person's UI, never a tracker: it lifts no stale state.
WEB_SOURCE = "web"
#: Source name of the bare ``obstacles`` key.
DEFAULT_SOURCE = "default"

#: key → (low, high, low included, high included, unit).
CONFIG_RANGES: dict[str, tuple[float, float, bool, bool, str]] = {
    "k_e": (0.0, 50.0, False, True, "1/s"),
    "k_o": (0.0, 50.0, False, True, "1/s"),
    "k_p": (0.0, 10.0, True, True, "1/s"),
    "v_rep_m_s": (0.0, 2.0, False, True, "m/s"),
    "d_safe_m": (0.0, 0.2, True, True, "m"),
    "d_crit_m": (0.0, 0.5, False, True, "m"),
    "r0_m": (0.0, 1.0, False, True, "m"),
    "r_max_m": (0.0, 2.0, False, True, "m"),
    "t_react_s": (0.0, 2.0, True, True, "s"),
    "xi_m_s": (0.0, 2.0, False, True, "m/s"),
    "gamma": (0.0, 1.0, False, True, ""),
    "max_damper_rows": (1.0, 64.0, True, True, ""),
    "obstacle_timeout_s": (0.0, 1.0, False, True, "s"),
    "servo_timeout_s": (0.0, 1.0, False, True, "s"),
}
SERVICE_KEYS = ("enabled", "scenario", "drop_source", "obstacle_timeout_s", "servo_timeout_s")

#: Pause at each end of the back-and-forth demo before the reverse path starts, s.
END_HOLD_S = 0.5
#: Angular acceleration of the servo reference's ramps, rad/s².
SERVO_ANGULAR_ACCEL_RAD_S2 = 2.0
#: Samples of q for the reach estimate.
REACH_SAMPLES = 4000
#: Longest wait for the planning thread in a goal request, s.
PLAN_WAIT_S = 5.0


class ServiceInputError(VeerError, ValueError):
    """An input message the service refuses (counted in ``rejected_messages``).

    Attributes:
        field: The offending field (``"frame"``).
        value: What was given.
        valid: What would have been accepted.
    """

    def __init__(self, field: str, value: Any, valid: str) -> None:
        self.field = field
        self.value = value
        self.valid = valid
        super().__init__(f"refused {field}={value!r}: expected {valid}")


def _range_text(key: str) -> str:
    lo, hi, lo_in, hi_in, unit = CONFIG_RANGES[key]
    text = f"{'[' if lo_in else '('}{lo:g}, {hi:g}{']' if hi_in else ')'}"
    return f"a number in {text} {unit}".rstrip()


def check_range(key: str, value: Any) -> float:
    """``value`` as a float if it lies in ``CONFIG_RANGES[key]``, else ConfigError."""
    lo, hi, lo_in, hi_in, _ = CONFIG_RANGES[key]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(key, value, _range_text(key))
    v = float(value)
    ok = math.isfinite(v) and (v >= lo if lo_in else v > lo) and (v <= hi if hi_in else v < hi)
    if not ok:
        raise ConfigError(key, value, _range_text(key))
    return v


def load_tracker_transform(path: str | Path) -> np.ndarray:
    """The tracker→base transform T_base_tracker (4, 4) from a JSON or TOML file.

    The file holds the 4×4 matrix (rows) either as the whole JSON document or under the key
    ``T_base_tracker`` (JSON object or TOML table). It maps tracker positions to the base
    frame, p_b = R p_t + t (the calibration of the paper's eq. 24).

    Raises:
        ConfigError: Unreadable file, or not a rigid 4×4 transform.
    """
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ConfigError("tracker_transform", str(p), f"a readable file ({exc})") from None
    try:
        data: Any = tomllib.loads(text) if p.suffix == ".toml" else json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError("tracker_transform", str(p), f"valid JSON or TOML ({exc})") from None
    if isinstance(data, dict):
        data = data.get("T_base_tracker")
    return check_transform(data)


def check_transform(value: Any) -> np.ndarray:
    """``value`` as a rigid (4, 4) transform, else ConfigError."""
    try:
        T = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        T = np.zeros(0)
    valid = "a rigid 4x4 transform [[R, t], [0, 0, 0, 1]] (key T_base_tracker)"
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise ConfigError("tracker_transform", value, valid)
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or not np.allclose(T[3], [0, 0, 0, 1]):
        raise ConfigError("tracker_transform", value, valid)
    if np.linalg.det(R) < 0:
        raise ConfigError("tracker_transform", value, valid)
    return T


def quat_wxyz(R: np.ndarray) -> list[float]:
    """The unit quaternion [w, x, y, z] of the rotation matrix ``R`` (3, 3).

    Eigen's own conversion (the one ``pin.Quaternion(R)`` runs, same signs), in plain
    Python: ``pin.Quaternion(R)`` with a C-ordered ``R`` leaks 80 bytes of native memory per
    call with eigenpy 3.13 (the column-major copy of ``R`` is never freed), and telemetry
    converts two rotations per tick, which was the controller's whole RSS growth at 1 kHz
    (about 9.5 MB/min).
    """
    m = np.asarray(R, dtype=float).tolist()
    trace = m[0][0] + m[1][1] + m[2][2]
    if trace > 0.0:
        t = math.sqrt(trace + 1.0)
        w = 0.5 * t
        t = 0.5 / t
        return [w, (m[2][1] - m[1][2]) * t, (m[0][2] - m[2][0]) * t, (m[1][0] - m[0][1]) * t]
    i = 0
    if m[1][1] > m[0][0]:
        i = 1
    if m[2][2] > m[i][i]:
        i = 2
    j = (i + 1) % 3
    k = (j + 1) % 3
    t = math.sqrt(m[i][i] - m[j][j] - m[k][k] + 1.0)
    xyz = [0.0, 0.0, 0.0]
    xyz[i] = 0.5 * t
    t = 0.5 / t
    xyz[j] = (m[j][i] + m[i][j]) * t
    xyz[k] = (m[k][i] + m[i][k]) * t
    return [(m[k][j] - m[j][k]) * t, *xyz]


def _rotation_from_wxyz(q: list[float]) -> np.ndarray:
    w, x, y, z = q
    return pin.Quaternion(w, x, y, z).normalized().toRotationMatrix()


def _angle(R: np.ndarray) -> float:
    c = (float(np.trace(R)) - 1.0) * 0.5
    return math.acos(min(1.0, max(-1.0, c)))


@dataclass
class _Source:
    """What one obstacle source last said."""

    name: str
    arrival: float
    obstacles: ObstacleSet
    last_pos: dict[Any, tuple[np.ndarray, float, np.ndarray]] = field(default_factory=dict)
    gone: bool = False

    @property
    def is_tracker(self) -> bool:
        return self.name != WEB_SOURCE


class _TimedReference:
    """A plan's reference that starts at the first tick it is sampled (then holds its end)."""

    def __init__(self, reference: Any, hold_s: float = 0.0) -> None:
        self.reference = reference
        self.hold_s = hold_s
        self.t_start: float | None = None

    def __call__(self, t_s: float) -> ReferenceSample:
        if self.t_start is None:
            self.t_start = t_s
        return self.reference.sample(max(0.0, t_s - self.t_start - self.hold_s))

    def done(self, t_s: float, extra_s: float) -> bool:
        """Whether the path ended ``extra_s`` ago (never before its first sample)."""
        if self.t_start is None:
            return False
        return t_s >= self.t_start + self.hold_s + self.reference.duration_s + extra_s


class _ServoReference:
    """Integrates the commanded tool twist into a reference pose (base frame).

    The twist ramps towards the command within ``a_lin`` (m/s²) and ``a_ang`` (rad/s²); a
    command older than ``timeout_s`` is a zero command, so the reference decelerates to a
    halt and holds its pose.
    """

    def __init__(
        self, start: ReferenceSample, t_s: float, a_lin: float, a_ang: float, timeout_s: float
    ) -> None:
        self.p = np.asarray(start.p_m, float).copy()
        self.R = np.asarray(start.R, float).copy()
        self.v = np.zeros(3)
        self.w = np.zeros(3)
        self.v_cmd = np.zeros(3)
        self.w_cmd = np.zeros(3)
        self.t_cmd = -math.inf
        self.t_last = t_s
        self.a_lin = a_lin
        self.a_ang = a_ang
        self.timeout_s = timeout_s

    def command(self, v: np.ndarray, w: np.ndarray, t_s: float) -> None:
        self.v_cmd, self.w_cmd, self.t_cmd = v, w, t_s

    @staticmethod
    def _ramp(x: np.ndarray, target: np.ndarray, step: float) -> np.ndarray:
        d = target - x
        n = float(np.linalg.norm(d))
        return target.copy() if n <= step else x + d * (step / n)

    def halted(self, t_s: float) -> bool:
        stale = t_s - self.t_cmd > self.timeout_s
        return stale and not self.v.any() and not self.w.any()

    def __call__(self, t_s: float) -> ReferenceSample:
        dt = max(0.0, t_s - self.t_last)
        self.t_last = t_s
        live = t_s - self.t_cmd <= self.timeout_s
        v_t = self.v_cmd if live else np.zeros(3)
        w_t = self.w_cmd if live else np.zeros(3)
        v_new = self._ramp(self.v, v_t, self.a_lin * dt)
        w_new = self._ramp(self.w, w_t, self.a_ang * dt)
        # Trapezoidal integration of the ramped twist.
        self.p = self.p + 0.5 * (self.v + v_new) * dt
        self.R = pin.exp3(0.5 * (self.w + w_new) * dt) @ self.R
        self.v, self.w = v_new, w_new
        return ReferenceSample(self.p.copy(), self.R.copy(), self.v.copy(), self.w.copy())


@dataclass(frozen=True)
class _Target:
    """Where the reference is going: a demo leg or a requested goal."""

    p_m: np.ndarray
    R_goal: np.ndarray | None
    v_max_m_s: float | None
    kind: str  # "demo" or "goal"


@dataclass(frozen=True)
class ServiceTick:
    """What one tick of the service decided.

    Attributes:
        dq: Joint velocity command, (n,) rad/s (finite, within the limits).
        output: The controller tick's whole output.
        telemetry: The Telemetry fields of this tick (without version, stamp, seq), built
            on first access from what the tick captured: the node publishes the command
            first and builds the telemetry after it (about 25 us off the command's path).
    """

    dq: np.ndarray
    output: TickOutput
    build_telemetry: Callable[[], dict[str, Any]] = field(repr=False, compare=False)

    @functools.cached_property
    def telemetry(self) -> dict[str, Any]:
        return self.build_telemetry()


@dataclass(frozen=True)
class PlanInfo:
    """The current plan, for the ``plan`` key.

    Attributes:
        raw: (N, 3) APF path, m. ``curve``: (K, 3) samples of the Bézier curve, m.
        duration_s, length_m: Of the timed reference. ``goal``: (3,) m.
        version: Increases with every new plan.
    """

    raw: np.ndarray
    curve: np.ndarray
    duration_s: float
    length_m: float
    goal: np.ndarray
    version: int


class ControlService:
    """The control service of one robot (see the module docstring).

    Args:
        robot: Robot name (``"ur5"``, ``"iiwa14"``).
        scenario: A shipped scenario name, a TOML path or a :class:`Scenario`; its robot
            must be ``robot``.
        law, mode, solver: Override the scenario's.
        enabled: Start enabled (else hold until ``{"enabled": true}``).
        no_obstacles: Run without any obstacle source (no NO_OBSTACLE_SOURCE hold).
        tracker_transform: T_base_tracker (4, 4), or None to refuse ``frame="tracker"``.
        obstacle_timeout_s: A tracker source silent this long is stale, s.
        servo_timeout_s: Servo commands older than this are dropped, s.
        state_timeout_s: No joint state for this long is STALE_STATE, s.
        back_and_forth: Run the scenario start ↔ goal until stopped.
    """

    def __init__(
        self,
        robot: str,
        scenario: str | Path | Scenario,
        *,
        law: str | None = None,
        mode: str | None = None,
        solver: str | None = None,
        enabled: bool = False,
        no_obstacles: bool = False,
        tracker_transform: np.ndarray | None = None,
        obstacle_timeout_s: float = 0.05,
        servo_timeout_s: float = 0.1,
        state_timeout_s: float = 0.02,
        back_and_forth: bool = True,
    ) -> None:
        sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        if sc.robot != robot:
            raise ConfigError("scenario", sc.name, f"a scenario for robot {robot!r}")
        self.scenario = sc
        self.robot: RobotModel = load_robot(robot, tool=sc.tool)
        self._planner_robot: RobotModel = load_robot(robot, tool=sc.tool)
        self.robot_name = robot
        self.obstacle_timeout_s = check_range("obstacle_timeout_s", obstacle_timeout_s)
        self.servo_timeout_s = check_range("servo_timeout_s", servo_timeout_s)
        self.state_timeout_s = float(state_timeout_s)
        self.no_obstacles = bool(no_obstacles)
        self.back_and_forth = bool(back_and_forth)
        self.tracker_transform = (
            None if tracker_transform is None else check_transform(tracker_transform)
        )
        law_name = law or sc.law
        solver_name = solver if solver is not None else (sc.solver if law is None else None)
        config = ControllerConfig(
            mode=check_mode(mode or sc.mode), law=law_name, solver=solver_name, params=sc.params
        )
        # Every law's kernels compiled before the first tick, not on a later law switch.
        warm_laws(self.robot, sc.params)
        # Each tick has half the control period until its proposal is ready: a law not back
        # by then less the DLS fallback's recent time is replaced by the DLS law's command
        # for that tick (a counted fallback), never a late one.
        self.controller = Controller(
            self.robot,
            config,
            dt_s=sc.dt_s,
            obstacle_timeout_s=self.obstacle_timeout_s,
            budget_s=0.5 * sc.dt_s,
        )
        self.reach_m = self._estimate_reach()
        self._lock = threading.RLock()
        self._enabled = bool(enabled)
        self._stopping = False
        # Planning takes milliseconds: never at the control thread's real-time priority.
        self._executor = concurrent.futures.ThreadPoolExecutor(
            1, thread_name_prefix="planner", initializer=normal_thread
        )
        self._pending: list[concurrent.futures.Future] = []
        self._sources: dict[str, _Source] = {}
        self._alive: set[str] = set()
        self._world: ObstacleSet | None = None
        self._statics = self._static_set(sc)
        self._t0: float | None = None
        self._t_last = 0.0
        self._q_last: np.ndarray | None = None
        self._dq_last = np.zeros(self.robot.nq)
        self._T_tool: np.ndarray | None = None
        self._last_ref: ReferenceSample | None = None
        self._last_state_arrival: float | None = None
        self._endpoints: tuple[np.ndarray, np.ndarray] | None = None
        self._leg = 1
        self._target: _Target | None = None
        self._timed: _TimedReference | None = None
        self._servo: _ServoReference | None = None
        self._ref_gen = 0
        self._plan: PlanInfo | None = None
        self._plan_version = 0
        self.counters: dict[str, int] = dict.fromkeys(TELEMETRY_COUNTERS, 0)
        self._prev_state = ""
        self._last_out: TickOutput | None = None
        self._servo_angular_ignored = False

    # ------------------------------------------------------------------ helpers

    def _estimate_reach(self) -> float:
        """Largest tool distance from the base over a sample of q (deterministic), m."""
        r = self._planner_robot
        rng = np.random.default_rng(0)
        lo, hi = r.q_min_rad, r.q_max_rad
        best = 0.0
        for _ in range(REACH_SAMPLES):
            r.update(rng.uniform(lo, hi))
            best = max(best, float(np.linalg.norm(r.T_world_tool()[:3, 3])))
        return best

    @staticmethod
    def _static_set(sc: Scenario) -> ObstacleSet:
        if not sc.static_obstacles:
            return ObstacleSet.empty()
        return ObstacleSet(
            np.array([s.center_m for s in sc.static_obstacles]),
            np.zeros((len(sc.static_obstacles), 3)),
            np.array([s.radius_m for s in sc.static_obstacles]),
        )

    def _clearance_m(self) -> float:
        return float(self.robot.region_radius_m[-1]) + self.scenario.params.d_safe_m

    def _plan_job(self, q: np.ndarray, target: _Target, sc: Scenario) -> tuple[Plan, np.ndarray]:
        """Plan from the tool at ``q`` to ``target`` around ``sc``'s static obstacles.

        Mirrors :func:`controller.sim.scenario.plan_scenario` (docs/architecture.md §4) with
        an explicit goal, orientation and speed. Runs on the planning thread only.
        """
        r = self._planner_robot
        r.update(q)
        T0 = r.T_world_tool()
        statics = [
            StaticObstacle(
                center_m=s.center_m, influence_radius_m=s.influence_radius_m, radius_m=s.radius_m
            )
            for s in sc.static_obstacles
        ]
        clearance = float(r.region_radius_m[-1]) + sc.params.d_safe_m + PLAN_MARGIN_M
        result = plan(
            T0[:3, 3].copy(),
            target.p_m,
            statics,
            apf=ApfParams(),
            clearance_m=clearance,
            v_max_m_s=target.v_max_m_s or sc.v_max_m_s,
            a_max_m_s2=sc.a_max_m_s2,
            R_start=T0[:3, :3].copy(),
            R_goal=target.R_goal,
        )
        return result, target.p_m

    def _install_plan(self, result: Plan, goal: np.ndarray, gen: int, hold_s: float) -> bool:
        with self._lock:
            if gen != self._ref_gen:
                return False
            self._timed = _TimedReference(result.reference, hold_s)
            self._servo = None
            self.controller.set_reference(self._timed)
            self._plan_version += 1
            u = np.linspace(0.0, float(len(result.curve.pieces)), 100)
            curve = np.array([result.curve.eval(x) for x in u])
            self._plan = PlanInfo(
                raw=np.asarray(result.raw_path, float),
                curve=curve,
                duration_s=float(result.reference.duration_s),
                length_m=float(result.reference.length_m),
                goal=np.asarray(goal, float).copy(),
                version=self._plan_version,
            )
            return True

    def _submit_plan(self, target: _Target, hold_s: float = 0.0) -> concurrent.futures.Future:
        """Plan to ``target`` from the last measured q on the planning thread; the result
        becomes the reference at the next tick unless the reference changed meanwhile."""
        with self._lock:
            self._ref_gen += 1
            gen = self._ref_gen
            self._target = target
            q = None if self._q_last is None else self._q_last.copy()
            sc = self.scenario
        if q is None:
            raise ConfigError("joint_state", None, "a joint state before planning")

        def job() -> tuple[Plan, np.ndarray]:
            result, goal = self._plan_job(q, target, sc)
            self._install_plan(result, goal, gen, hold_s)
            return result, goal

        fut = self._executor.submit(job)
        self._pending = [f for f in self._pending if not f.done()] + [fut]
        return fut

    def _hold_here(self) -> None:
        """Reference := the last measured tool pose (held), no target."""
        with self._lock:
            self._ref_gen += 1
            self._target = None
            self._timed = None
            self._servo = None
            if self._T_tool is not None:
                T = self._T_tool
                self.controller.set_reference(
                    ConstantPoseReference(T[:3, 3].copy(), T[:3, :3].copy()).sample
                )

    def _resume(self) -> None:
        """Replan from the current pose towards the current target (or hold here)."""
        target = self._target
        self._hold_here()
        if target is not None and self._q_last is not None:
            self._submit_plan(target, hold_s=0.0)

    def wait_idle(self, timeout_s: float = 5.0) -> None:
        """Wait for the planning thread's pending jobs (for lockstep tests); re-raises a
        job's error."""
        for fut in list(self._pending):
            fut.result(timeout=timeout_s)

    def close(self) -> None:
        """Stop the planning thread."""
        self._executor.shutdown(wait=True, cancel_futures=True)

    # ------------------------------------------------------------------ inputs

    def reject(self, reason: str = "") -> None:
        """Count one refused input message (the node calls it for undecodable payloads)."""
        self.counters["rejected_messages"] += 1

    def on_obstacles(self, source: str | None, msg: Obstacles, now: float) -> None:
        """Take one Obstacles message of ``source`` (None: the bare key, ``"default"``).

        Velocities missing from the message are estimated from the previous position of the
        same id in the same source (arrival times). A ``tracker`` frame is mapped into the
        base frame by the tracker transform.

        Raises:
            ServiceInputError: ``frame="tracker"`` without a tracker transform (counted).
        """
        name = source or DEFAULT_SOURCE
        T = None
        if msg.frame == "tracker":
            if self.tracker_transform is None:
                self.reject()
                raise ServiceInputError(
                    "frame", "tracker", "base, or tracker with --tracker-transform FILE"
                )
            T = self.tracker_transform
        prev = self._sources.get(name)
        last_pos = prev.last_pos if prev is not None else {}
        m = len(msg.obstacles)
        pos = np.array([o.position for o in msg.obstacles], float).reshape(m, 3)
        rad = np.array([o.radius for o in msg.obstacles], float)
        vel = np.zeros((m, 3))
        given = [o.velocity is not None for o in msg.obstacles]
        for i, o in enumerate(msg.obstacles):
            if o.velocity is not None:
                vel[i] = o.velocity
        if T is not None and m:
            pos = pos @ T[:3, :3].T + T[:3, 3]
            vel = vel @ T[:3, :3].T
        new_last: dict[Any, tuple[np.ndarray, float, np.ndarray]] = {}
        for i, o in enumerate(msg.obstacles):
            if not given[i]:
                old = last_pos.get(o.id)
                if old is not None:
                    dt = now - old[1]
                    vel[i] = (pos[i] - old[0]) / dt if dt >= 1e-3 else old[2]
            new_last[o.id] = (pos[i].copy(), now, vel[i].copy())
        if msg.cloud is not None and msg.cloud.xyz:
            pts = np.asarray(msg.cloud.xyz, float).reshape(-1, 3)
            if T is not None:
                pts = pts @ T[:3, :3].T + T[:3, 3]
            pos = np.vstack([pos, pts])
            vel = np.vstack([vel, np.zeros_like(pts)])
            rad = np.concatenate([rad, np.full(len(pts), msg.cloud.radius)])
        src = _Source(name, now, ObstacleSet(pos, vel, rad), new_last)
        src.gone = prev.gone if prev is not None and name not in self._alive else False
        self._sources[name] = src
        self._world = None

    def on_liveliness(self, node: str, alive: bool, now: float) -> None:
        """A liveliness token of ``node`` appeared or went away: a tracker source whose
        token goes away is stale at once."""
        if alive:
            self._alive.add(node)
        else:
            self._alive.discard(node)
        src = self._sources.get(node)
        if src is not None:
            src.gone = not alive

    def on_servo(self, msg: Servo, now: float) -> None:
        """A servo twist (base or tool frame) arrived: the reference follows it.

        Ignored while disabled. In Reduced mode the angular part is ignored (telemetry
        ``servo_angular_ignored``).
        """
        if not self._enabled or self._t0 is None or self._last_ref is None:
            return
        t = now - self._t0
        v = np.asarray(msg.linear, float)
        w = np.asarray(msg.angular, float)
        if msg.frame == "tool" and self._T_tool is not None:
            R = self._T_tool[:3, :3]
            v, w = R @ v, R @ w
        reduced = self.controller.config.mode == "reduced"
        self._servo_angular_ignored = reduced and bool(w.any())
        if reduced:
            w = np.zeros(3)
        with self._lock:
            if self._servo is None:
                self._ref_gen += 1
                self._target = None
                self._timed = None
                self._servo = _ServoReference(
                    self._last_ref,
                    self._t_last,
                    self.scenario.a_max_m_s2,
                    SERVO_ANGULAR_ACCEL_RAD_S2,
                    self.servo_timeout_s,
                )
                self.controller.set_reference(self._servo)
            self._servo.command(v, w, t)

    # ------------------------------------------------------------------ world

    def _world_set(self) -> ObstacleSet:
        if self._world is None:
            parts = [self._statics] + [s.obstacles for s in self._sources.values()]
            parts = [p for p in parts if len(p)]
            if not parts:
                self._world = ObstacleSet.empty()
            elif len(parts) == 1:
                self._world = parts[0]
            else:
                self._world = ObstacleSet(
                    np.vstack([p.position_m for p in parts]),
                    np.vstack([p.velocity_m_s for p in parts]),
                    np.concatenate([p.radius_m for p in parts]),
                )
        return self._world

    def obstacle_age_s(self, now: float) -> tuple[float, str]:
        """(age of the stalest live tracker source, state): ``inf`` and NO_OBSTACLE_SOURCE
        before any tracker spoke (unless ``no_obstacles``); ``inf`` for a source whose
        liveliness token went away."""
        trackers = [s for s in self._sources.values() if s.is_tracker]
        if not trackers:
            return (0.0, OK) if self.no_obstacles else (math.inf, NO_OBSTACLE_SOURCE)
        age = 0.0
        for s in trackers:
            age = max(age, math.inf if s.gone else now - s.arrival)
        return age, (STALE_OBSTACLES if age > self.obstacle_timeout_s else OK)

    @property
    def sources(self) -> tuple[str, ...]:
        """Names of the obstacle sources heard from (and not dropped)."""
        return tuple(self._sources)

    # ------------------------------------------------------------------ the tick

    def _first_state(self, q: np.ndarray, now: float) -> None:
        self._t0 = now
        self.robot.update(q)
        self._T_tool = self.robot.T_world_tool().copy()
        self.controller.q_posture = q.copy()
        p0 = self._T_tool[:3, 3].copy()
        sc = self.scenario
        goal = sc.goal_position_m if sc.goal_position_m is not None else p0 + sc.goal_offset_m
        self._endpoints = (p0, np.asarray(goal, float).copy())
        self._leg = 1
        self._hold_here()
        self._target = _Target(self._endpoints[1], None, None, "demo")
        self._submit_plan(self._target, hold_s=sc.t_hold_s)

    def _schedule(self, t: float) -> None:
        """Back and forth: once a demo leg has ended (plus a hold), plan the reverse one."""
        timed, target = self._timed, self._target
        if (
            self.back_and_forth
            and self._enabled
            and timed is not None
            and target is not None
            and target.kind == "demo"
            and self._endpoints is not None
            and timed.done(t, END_HOLD_S)
        ):
            self._leg = 1 - self._leg
            self._timed = None
            self._submit_plan(_Target(self._endpoints[self._leg], None, None, "demo"))

    def on_joint_state(
        self, q: np.ndarray, now: float, dq_measured: np.ndarray | None = None
    ) -> ServiceTick:
        """One control tick for the measured ``q`` (n,) rad arriving at ``now`` (monotonic s).

        ``dq_measured`` (n,) rad/s, the robot's own velocity, is where the acceleration limit
        starts from after a gap in the states (None: zero).

        Raises:
            ServiceInputError: ``q`` has the wrong length or is not finite (counted).
        """
        q = np.asarray(q, dtype=float)
        if q.shape != (self.robot.nq,) or not np.isfinite(q).all():
            self.reject()
            raise ServiceInputError("q", q.shape, f"{self.robot.nq} finite joint positions")
        if self._t0 is None:
            self._q_last = q.copy()
            self._first_state(q, now)
        resumed = (
            self._last_state_arrival is not None
            and now - self._last_state_arrival > self.state_timeout_s
        )
        self._last_state_arrival = now
        if resumed:
            # After a gap the last command is no longer what the arm does: start the
            # acceleration limit from the measured velocity.
            self.counters["state_gaps"] += 1
            dq0 = None
            if dq_measured is not None:
                dq0 = np.asarray(dq_measured, float)
                if dq0.shape != q.shape or not np.isfinite(dq0).all():
                    dq0 = None
            self.controller.reset(dq0)
        t = now - self._t0
        self._t_last = t
        self._q_last = q.copy()
        self._schedule(t)
        age, obs_state = self.obstacle_age_s(now)
        hold = (not self._enabled) or self._stopping
        ref = None
        if hold and self._T_tool is not None:
            T = self._T_tool
            ref = ReferenceSample(T[:3, 3].copy(), T[:3, :3].copy(), np.zeros(3), np.zeros(3))
        out = self.controller.tick(TickInput(t, q, ref, self._world_set(), age, hold=hold))
        self._T_tool = self.robot.T_world_tool().copy()
        self._last_ref = out.reference
        self._last_out = out
        self._dq_last = out.command.dq
        if not np.isfinite(out.command.dq).all():  # the supervisor guarantees it; belt too
            raise ServiceInputError("dq", "non-finite", "a finite command")
        state = self._state_of(out, obs_state)
        self._count(state, out)
        # What the telemetry reads that a later tick or a config change would alter.
        snapshot = (
            self._T_tool,
            dict(self.counters),
            self._enabled,
            self.scenario.name,
            self._servo_angular_ignored,
        )
        return ServiceTick(
            out.command.dq, out, functools.partial(self._telemetry, out, state, snapshot)
        )

    def _state_of(self, out: TickOutput, obs_state: str) -> str:
        ev = out.command.events
        if obs_state == NO_OBSTACLE_SOURCE:
            return NO_OBSTACLE_SOURCE
        if LAW_FAILURE in ev or NON_FINITE in ev:
            return LAW_FAILURE
        if STALE_OBSTACLES in ev:
            return STALE_OBSTACLES
        if PROTECTIVE_STOP in ev:
            return PROTECTIVE_STOP
        if not self._enabled:
            return DISABLED
        return OK

    def _count(self, state: str, out: TickOutput | None) -> None:
        prev = self._prev_state
        if state != prev:
            if state in (STALE_OBSTACLES, STALE_STATE, NO_OBSTACLE_SOURCE):
                self.counters["stale_periods"] += 1
            if state == PROTECTIVE_STOP:
                self.counters["protective_stops"] += 1
        if out is not None and out.fallback:
            self.counters["fallbacks"] += 1
        self._prev_state = state

    def _telemetry(
        self, out: TickOutput, state: str, snapshot: tuple[np.ndarray, dict, bool, str, bool]
    ) -> dict[str, Any]:
        T, counters, enabled, scenario, servo_angular_ignored = snapshot
        ref = out.reference
        cfg = out.config
        err_p = float(np.linalg.norm(ref.p_m - T[:3, 3]))
        err_r = _angle(ref.R.T @ T[:3, :3])
        names = self.robot.region_names
        return {
            "mode": cfg.mode,
            "law": cfg.law,
            "solver": cfg.solver,
            "enabled": enabled,
            "scenario": scenario,
            "supervisor": state,
            "min_dist_m": out.min_dist_m if math.isfinite(out.min_dist_m) else None,
            "closest_region": names[out.closest_region] if out.closest_region >= 0 else None,
            "slack": max(0.0, float(out.law_output.slack)),
            "tick_us": float(out.timings.total_us),
            "solve_us": max(0.0, float(out.timings.solve_us)),
            "tool_error_m": err_p,
            "tool_error_rad": err_r,
            "q": out.state.q.tolist(),
            "dq": out.command.dq.tolist(),
            "tool_pose": [*T[:3, 3].tolist(), *quat_wxyz(T[:3, :3])],
            "counters": counters,
            "servo_angular_ignored": servo_angular_ignored,
            "ref_pose": [*np.asarray(ref.p_m).tolist(), *quat_wxyz(ref.R)],
        }

    def idle_telemetry(self, now: float) -> dict[str, Any]:
        """Telemetry while no joint state arrives: ``STALE_STATE`` after ``state_timeout_s``
        (or before the first state); the last known q, zero dq (no command is sent)."""
        last = self._last_state_arrival
        stale = last is None or now - last > self.state_timeout_s
        if stale:
            self._count(STALE_STATE, None)
        cfg = self.controller.config
        n = self.robot.nq
        q = self._q_last.tolist() if self._q_last is not None else [0.0] * n
        T = self._T_tool
        pose = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]
        ref = self._last_ref  # the last tick's reference (None before the first tick)
        if T is not None:
            pose = [*T[:3, 3].tolist(), *quat_wxyz(T[:3, :3])]
        return {
            "mode": cfg.mode,
            "law": cfg.law,
            "solver": cfg.solver,
            "enabled": self._enabled,
            "scenario": self.scenario.name,
            "supervisor": STALE_STATE if stale else self._prev_state or OK,
            "min_dist_m": None,
            "closest_region": None,
            "slack": 0.0,
            "tick_us": 0.0,
            "solve_us": 0.0,
            "tool_error_m": 0.0,
            "tool_error_rad": 0.0,
            "q": q,
            "dq": [0.0] * n,
            "tool_pose": pose,
            "counters": dict(self.counters),
            "servo_angular_ignored": self._servo_angular_ignored,
            "ref_pose": None if ref is None else [*np.asarray(ref.p_m).tolist(), *quat_wxyz(ref.R)],
        }

    # ------------------------------------------------------------------ stop

    def stop(self) -> None:
        """Shut down: every later tick decelerates to zero within the acceleration limit."""
        self._stopping = True

    @property
    def dq_prev(self) -> np.ndarray:
        """The last command, (n,) rad/s."""
        return self.controller.dq_prev

    # ------------------------------------------------------------------ config

    @property
    def enabled(self) -> bool:
        """Whether the service tracks its reference (else it holds)."""
        return self._enabled

    def get_config(self) -> dict[str, Any]:
        """The configuration as a flat dict: mode, law, solver, every gain by name,
        enabled, scenario and the timeouts."""
        flat = config_summary(self.controller.config)
        flat.update(
            enabled=self._enabled,
            scenario=self.scenario.name,
            obstacle_timeout_s=self.obstacle_timeout_s,
            servo_timeout_s=self.servo_timeout_s,
            state_timeout_s=self.state_timeout_s,
            no_obstacles=self.no_obstacles,
            sources=list(self._sources),
        )
        return flat

    def apply_config(self, changes: Mapping[str, Any]) -> dict[str, Any]:
        """Validate ``changes`` whole and apply them at the next tick boundary.

        Keys: ``mode``, ``law``, ``solver``, any gain of ControlParams (ranges in
        :data:`CONFIG_RANGES`), ``enabled`` (bool), ``scenario`` (a shipped name for this
        robot: reloads its goal, static obstacles and gains, replans from the current pose),
        ``drop_source`` (a source name), ``obstacle_timeout_s``, ``servo_timeout_s``.
        A law that needs setup is built here (the caller's thread), then submitted.

        Returns:
            The new configuration (:meth:`get_config`).

        Raises:
            ConfigError: Naming the first bad field and what is allowed; nothing applied.
        """
        if not isinstance(changes, Mapping):
            raise ConfigError("config", changes, "a JSON object of changes")
        changes = dict(changes)
        rest = {k: v for k, v in changes.items() if k not in SERVICE_KEYS}
        for key, value in rest.items():
            if key in CONFIG_RANGES:
                check_range(key, value)
        enabled = changes.get("enabled", self._enabled)
        if not isinstance(enabled, bool):
            raise ConfigError("enabled", enabled, "true or false")
        new_sc: Scenario | None = None
        if "scenario" in changes:
            name = changes["scenario"]
            names = scenario_names()
            if not isinstance(name, str) or name not in names:
                raise ConfigError("scenario", name, ", ".join(names))
            new_sc = load_scenario(name)
            if not self._compatible(new_sc):
                shipped = [n for n in names if self._compatible(load_scenario(n))]
                raise ConfigError("scenario", name, ", ".join(shipped))
        drop = changes.get("drop_source")
        if drop is not None and drop not in self._sources:
            raise ConfigError("drop_source", drop, ", ".join(self._sources) or "(no source)")
        obs_to = self.obstacle_timeout_s
        if "obstacle_timeout_s" in changes:
            obs_to = check_range("obstacle_timeout_s", changes["obstacle_timeout_s"])
        servo_to = self.servo_timeout_s
        if "servo_timeout_s" in changes:
            servo_to = check_range("servo_timeout_s", changes["servo_timeout_s"])
        prepared = None
        if rest or new_sc is not None or obs_to != self.obstacle_timeout_s:
            base = self.controller.config
            if new_sc is not None:
                base = replace(base, params=new_sc.params)
            config = base.with_changes(rest)
            old_to = self.controller.obstacle_timeout_s
            self.controller.obstacle_timeout_s = obs_to
            try:
                prepared = self.controller.prepare(config)
            finally:
                self.controller.obstacle_timeout_s = old_to
        # Everything validated and built: apply.
        with self._lock:
            if prepared is not None:
                self.controller.obstacle_timeout_s = obs_to
                self.controller.submit(prepared)
            self.obstacle_timeout_s = obs_to
            self.servo_timeout_s = servo_to
            if drop is not None:
                del self._sources[drop]
                self._world = None
            if new_sc is not None:
                self.scenario = new_sc
                self._statics = self._static_set(new_sc)
                self._world = None
                if self._T_tool is not None:
                    p0 = self._T_tool[:3, 3].copy()
                    goal = (
                        new_sc.goal_position_m
                        if new_sc.goal_position_m is not None
                        else p0 + new_sc.goal_offset_m
                    )
                    self._endpoints = (p0, np.asarray(goal, float).copy())
                    self._leg = 1
                    self._target = _Target(self._endpoints[1], None, None, "demo")
                    if self._enabled and enabled:
                        self._resume()
            was = self._enabled
            self._enabled = enabled
            if was and not enabled:
                self._ref_gen += 1  # a plan in flight is dropped; the target is kept
                self._timed = None
                self._servo = None
            elif enabled and not was and self._q_last is not None:
                self._resume()
        out = self.get_config()
        if prepared is not None:
            out.update(config_summary(prepared.config))
        return out

    def _compatible(self, sc: Scenario) -> bool:
        """Whether ``sc`` runs on this robot and tool (the model is loaded once)."""
        return sc.robot == self.robot_name and sc.tool == self.scenario.tool

    # ------------------------------------------------------------------ goals

    def check_goal(self, position_m: np.ndarray) -> None:
        """Refuse a goal beyond the arm's reach or inside a static obstacle.

        Raises:
            ConfigError: ``field="position"`` with the allowed region.
        """
        p = np.asarray(position_m, float)
        dist = float(np.linalg.norm(p))
        if dist > self.reach_m:
            raise ConfigError(
                "position", p.tolist(), f"a point within {self.reach_m:.3f} m of the base"
            )
        clearance = self._clearance_m()
        for i, s in enumerate(self.scenario.static_obstacles):
            if float(np.linalg.norm(p - s.center_m)) < s.radius_m + clearance:
                raise ConfigError(
                    "position",
                    p.tolist(),
                    f"a point at least {s.radius_m + clearance:.3f} m from static obstacle "
                    f"{i} at {s.center_m.tolist()}",
                )

    def request_goal(self, msg: GoalRequest) -> dict[str, Any]:
        """Plan to a new goal from the current pose and swap the reference at a tick boundary.

        Returns:
            ``{"goal", "length_m", "duration_s"}``.

        Raises:
            ConfigError: Out of reach, inside a static obstacle, or no joint state yet.
            PlanningError: The planner stalled (``position_m`` says where).
        """
        p = np.asarray(msg.position, float)
        self.check_goal(p)
        R_goal = None if msg.orientation is None else _rotation_from_wxyz(msg.orientation)
        target = _Target(p, R_goal, msg.v_max, "goal")
        if not self._enabled:
            with self._lock:
                self._target = target
            return {"goal": p.tolist(), "length_m": None, "duration_s": None, "enabled": False}
        fut = self._submit_plan(target)
        result, _ = fut.result(timeout=PLAN_WAIT_S)
        return {
            "goal": p.tolist(),
            "length_m": float(result.reference.length_m),
            "duration_s": float(result.reference.duration_s),
        }

    @property
    def plan_info(self) -> PlanInfo | None:
        """The current plan, or None before the first."""
        return self._plan


def planning_error_text(exc: PlanningError) -> str:
    """A reply message naming where the planner stalled."""
    pos = ", ".join(f"{x:.3f}" for x in exc.position_m)
    return f"{exc} (planner stalled at ({pos}) m after {exc.iteration} iterations)"


__all__ = [
    "CONFIG_RANGES",
    "DISABLED",
    "NO_OBSTACLE_SOURCE",
    "OK",
    "STALE_STATE",
    "STATES",
    "WEB_SOURCE",
    "ControlService",
    "PlanInfo",
    "ServiceInputError",
    "ServiceTick",
    "check_range",
    "check_transform",
    "load_tracker_transform",
    "planning_error_text",
    "quat_wxyz",
]
