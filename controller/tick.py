"""The one control tick (docs/architecture.md §2).

:class:`Controller` owns everything that lives from one tick to the next — the previous
command, the law and its warm-started solvers, the supervisor, the reference, the posture
target — and does one tick::

    out = controller.tick(TickInput(t_s, q, reference, obstacles, obstacle_age_s))

kinematic update → region–obstacle distances → law → supervisor → command. The offline
run, the benchmarks, the contract tests and the network service all call it; none of them
composes a tick itself.

Configuration changes (mode, law, solver, gains) are validated whole when they are asked
for, built off the tick (:meth:`Controller.prepare`, which may be slow for the mink law),
and applied at the next tick boundary. They are bumpless: the previous command carries
over, so the first command of the new law or mode is held to the acceleration limit from
the last command of the old one by the supervisor.
"""

from __future__ import annotations

import dataclasses
import statistics
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from controller.errors import ConfigError
from controller.laws import Law, LawOutput, LawStatus, TickState, make_law, resolve_solver
from controller.params import ControlParams, Mode, check_mode
from controller.safety_filter import FilterParams, SafetyFilter
from controller.supervisor import FALLBACK, SupervisedCommand, Supervisor, World
from robots import RobotModel
from tasks.geometry import RegionDistances, frame_region_distances, region_distances
from tasks.joint_limits import JointLimits
from tasks.obstacles import ObstacleSet
from tasks.reference_sample import ReferenceSample

#: A reference as the controller holds it: tick time (s) → desired tool motion.
ReferenceFn = Callable[[float], ReferenceSample]

#: Keys of a configuration change besides the gains (:class:`ControlParams` fields).
CONFIG_KEYS: tuple[str, ...] = ("mode", "law", "solver", "safety_filter")


@dataclass(frozen=True)
class ControllerConfig:
    """What a person or a scenario may change between ticks.

    Attributes:
        mode: ``"full"`` or ``"reduced"`` (tool orientation held).
        law: A name from :data:`controller.laws.LAW_NAMES`.
        solver: The law's QP solver, resolved (None for a closed-form law).
        params: Gains and thresholds.
        safety_filter: Pass every proposal through the supervisor's safety filter (the
            default); False runs the law raw, with uniform scaling and the protective stop
            below d_s (``--no-filter``, for experiments).
    """

    mode: Mode = "full"
    law: str = "dls"
    solver: str | None = None
    params: ControlParams = field(default_factory=ControlParams)
    safety_filter: bool = True

    def __post_init__(self) -> None:
        check_mode(self.mode)
        object.__setattr__(self, "solver", resolve_solver(self.law, self.solver))

    def with_changes(self, changes: Mapping[str, Any]) -> ControllerConfig:
        """A new config with ``changes`` applied, validated as a whole.

        ``changes`` holds ``mode``, ``law``, ``solver`` and any gain of
        :class:`ControlParams` under its own name (``k_e``, ``d_safe_m``, ``dls`` and ``qp``
        as tables). A law change without a solver keeps the current solver when the new law
        accepts it, else takes the new law's default.

        Raises:
            ConfigError: Naming the first bad field and what would have been accepted;
                nothing is applied then.
        """
        rest = {k: v for k, v in changes.items() if k not in CONFIG_KEYS}
        mode = changes.get("mode", self.mode)
        if not isinstance(mode, str):
            raise ConfigError("mode", mode, "full, reduced")
        law = changes.get("law", self.law)
        if not isinstance(law, str):
            raise ConfigError("law", law, "a law name")
        if "solver" in changes:
            solver = changes["solver"]
        elif law == self.law:
            solver = self.solver
        else:
            solver = self._carried_solver(law)
        safety_filter = changes.get("safety_filter", self.safety_filter)
        if not isinstance(safety_filter, bool):
            raise ConfigError("safety_filter", safety_filter, "true or false")
        params = self.params.with_overrides(rest) if rest else self.params
        return ControllerConfig(
            mode=check_mode(mode),
            law=law,
            solver=solver,
            params=params,
            safety_filter=safety_filter,
        )

    def _carried_solver(self, law: str) -> str | None:
        try:
            return resolve_solver(law, self.solver)
        except ConfigError:
            return resolve_solver(law, None)


def filter_params_of(params: ControlParams) -> FilterParams:
    """The safety filter's parameters drawn from the gains (one name per parameter)."""
    return FilterParams(
        xi_m_s=params.xi_m_s,
        d_safe_m=params.d_safe_m,
        k_o=params.k_o,
        w_position=params.qp.position,
        w_orientation=params.qp.orientation,
    )


@dataclass(frozen=True)
class PreparedConfig:
    """A validated config and the law built for it, ready to swap in at a tick boundary.

    ``fallback`` is the DLS law that replaces the law on a tick where it fails or runs past
    the tick's budget (None when the law is DLS itself).
    """

    config: ControllerConfig
    law: Law
    supervisor: Supervisor
    fallback: Law | None = None


@dataclass(frozen=True)
class TickInput:
    """What one tick reads.

    Attributes:
        t_s: Tick time, s (the controller's reference is sampled at it).
        q: Measured joint positions, (n,) rad.
        reference: Desired tool motion for this tick; None samples the controller's own
            reference (:meth:`Controller.set_reference`) at ``t_s``.
        obstacles: Obstacles in the base frame.
        obstacle_age_s: Age of the obstacle data at the controller, s (arrival time).
        hold: Decelerate to a stop within the acceleration limit whatever the law proposes
            (the supervisor reports ``HOLD``); the law still runs, so it stays warm.
    """

    t_s: float
    q: np.ndarray
    reference: ReferenceSample | None
    obstacles: ObstacleSet
    obstacle_age_s: float = 0.0
    hold: bool = False


#: DLS fallbacks whose upper median time is the budget's reserve for one (Controller,
#: budget_s).
FALLBACK_WINDOW = 8


@dataclass(frozen=True)
class TickTimings:
    """Where one tick's wall time went, µs.

    Attributes:
        reference_us: Sampling the controller's own reference (0 when given one).
        kinematics_us: ``RobotModel.update``.
        distances_us: Region–obstacle distances, the minimum and the closest pair.
        law_us: The law, its solver included (``solve_us`` of it in the solver), and the
            DLS fallback when it ran.
        supervisor_us: The supervisor's checks and limits.
        total_us: The whole tick.
    """

    reference_us: float
    kinematics_us: float
    distances_us: float
    law_us: float
    solve_us: float
    supervisor_us: float
    total_us: float


@dataclass(frozen=True)
class TickOutput:
    """What one tick decided.

    Attributes:
        command: The supervisor's command (what goes to the robot) and its events.
        law_output: The law's own proposal, before the supervisor.
        state: What the law read (kinematics updated at ``q``): its build steps can be
            re-run from it (``law.pieces(state)``) for inspection or replay.
        reference: The reference sample the tick tracked.
        distances: Region × obstacle distances, or None without obstacles.
        min_dist_m: Smallest region–obstacle surface distance (inf without obstacles).
        closest_region: Index of the region of the closest pair (-1 without obstacles).
        config: The configuration this tick ran with.
        timings: Phase timings.
        fallback: Why the DLS fallback's command replaced the law's on this tick (the law
            failed, or ran past the budget), or "" when it did not.
    """

    command: SupervisedCommand
    law_output: LawOutput
    state: TickState
    reference: ReferenceSample
    distances: RegionDistances | None
    min_dist_m: float
    closest_region: int
    config: ControllerConfig
    timings: TickTimings
    fallback: str = ""


class Controller:
    """The control loop's state and its one tick.

    Args:
        robot: Kinematic model (the controller updates it once per tick).
        config: Initial mode, law, solver and gains.
        dt_s: Control period, s (> 0).
        q_posture: Posture the redundant directions drift towards, (n,) rad; None = the
            robot's home pose.
        reference: Desired tool motion as a function of tick time; may be swapped later.
        obstacle_timeout_s: Obstacle data older than this stops the arm.
        budget_s: Time a tick may take until its command's proposal is ready (the law's,
            or the DLS fallback's in its place), s, counted from the tick's start
            (kinematics and distances included: a dense point cloud leaves the law less).
            The law must return by the budget less a reserve for the fallback (the upper
            median time of the last :data:`FALLBACK_WINDOW` fallbacks; 0 before the
            first): past that deadline, the tick's command comes from the DLS law instead
            (counted in :attr:`fallbacks`). The law's solver calls get what is left before
            the deadline as their time limit (``TickState.deadline_ns``), and a solve
            stopped there is a failed law.
            None (the default, for offline runs whose results must not depend on the
            machine's load) never replaces a slow law and gives the solvers no limit; a
            failed law is replaced always.

    Thread safety: :meth:`tick` runs on one thread (the control loop); :meth:`request`,
    :meth:`submit` and :meth:`set_reference` may be called from any thread and take effect
    at the start of the next tick.
    """

    def __init__(
        self,
        robot: RobotModel,
        config: ControllerConfig,
        *,
        dt_s: float,
        q_posture: np.ndarray | None = None,
        reference: ReferenceFn | None = None,
        obstacle_timeout_s: float = 0.05,
        budget_s: float | None = None,
    ) -> None:
        if not dt_s > 0.0:
            raise ConfigError("dt_s", dt_s, "a period > 0 s")
        if budget_s is not None and not budget_s > 0.0:
            raise ConfigError("budget_s", budget_s, "None or a time > 0 s")
        self.budget_ns = None if budget_s is None else int(budget_s * 1e9)
        #: Ticks whose command came from the DLS fallback.
        self.fallbacks = 0
        self.robot = robot
        self.dt_s = float(dt_s)
        self.obstacle_timeout_s = float(obstacle_timeout_s)
        self.q_posture = None if q_posture is None else np.asarray(q_posture, float).copy()
        prepared = self.prepare(config)
        self._config = prepared.config
        self._law = prepared.law
        self._supervisor = prepared.supervisor
        self._fallback = prepared.fallback
        #: Times the last DLS fallbacks took, ns, and their upper median (the larger of the two
        #: middle ones, kept in integer ns): the budget's reserve.
        self._fallback_ns: deque[int] = deque(maxlen=FALLBACK_WINDOW)
        self._reserve_ns = 0
        self._reference = reference
        self._distance_inputs = robot.region_distance_inputs()
        self._influence: tuple = (0.0, 0.0, 0.0, None)  # gains of the cloud summary, params
        self._dq_prev = np.zeros(robot.nq)
        self._lock = threading.Lock()
        self._pending_config: PreparedConfig | None = None
        self._pending_reference: ReferenceFn | None = None

    # ------------------------------------------------------------------ configuration

    @property
    def config(self) -> ControllerConfig:
        """The configuration the last (or next, if none pending) tick runs with."""
        return self._config

    @property
    def law(self) -> Law:
        """The law in use."""
        return self._law

    @property
    def supervisor(self) -> Supervisor:
        """The supervisor in use."""
        return self._supervisor

    @property
    def dq_prev(self) -> np.ndarray:
        """The last command sent, (n,) rad/s (a copy)."""
        return self._dq_prev.copy()

    @property
    def fallback_reserve_s(self) -> float:
        """What the budget keeps for a DLS fallback, s: the upper median time of the last ones
        (0 before the first, and without a budget none is kept)."""
        return self._reserve_ns * 1e-9

    def prepare(self, config: ControllerConfig) -> PreparedConfig:
        """Build the law and supervisor for ``config`` (may take milliseconds: mink compiles
        a MuJoCo model). Safe on any thread; touches no state of the running loop."""
        law = make_law(config.law, self.robot, config.params, solver=config.solver)
        fallback = None if config.law == "dls" else make_law("dls", self.robot, config.params)
        robot, params = self.robot, config.params
        safety_filter = None
        if config.safety_filter:
            limits = JointLimits(
                robot.q_min_rad,
                robot.q_max_rad,
                robot.dq_max_rad_s,
                robot.ddq_max_rad_s2,
                self.dt_s,
                params.gamma,
            )
            safety_filter = SafetyFilter(robot, filter_params_of(params), limits)
        supervisor = Supervisor(
            robot.q_min_rad,
            robot.q_max_rad,
            robot.dq_max_rad_s,
            robot.ddq_max_rad_s2,
            params.d_safe_m,
            obstacle_timeout_s=self.obstacle_timeout_s,
            safety_filter=safety_filter,
            repulsion=params.repulsion,
        )
        return PreparedConfig(config, law, supervisor, fallback)

    def submit(self, prepared: PreparedConfig) -> None:
        """Swap ``prepared`` in at the next tick boundary (a later submit replaces it)."""
        with self._lock:
            self._pending_config = prepared

    def request(self, changes: Mapping[str, Any]) -> ControllerConfig:
        """Validate ``changes`` against the current (or pending) config, build it and
        submit it; returns the config that the next tick will run with.

        Raises:
            ConfigError: On the first bad field; nothing changes then.
        """
        with self._lock:
            base = self._pending_config.config if self._pending_config else self._config
        config = base.with_changes(changes)
        self.submit(self.prepare(config))
        return config

    def set_reference(self, reference: ReferenceFn) -> None:
        """Track ``reference`` from the next tick on."""
        with self._lock:
            self._pending_reference = reference

    def reset(self, dq_prev: np.ndarray | None = None) -> None:
        """Forget the previous command (zero, or ``dq_prev``) and the solvers' warm starts."""
        n = self.robot.nq
        self._dq_prev = np.zeros(n) if dq_prev is None else np.asarray(dq_prev, float).copy()
        self._law.reset()

    def _apply_pending(self) -> None:
        with self._lock:
            prepared, self._pending_config = self._pending_config, None
            reference, self._pending_reference = self._pending_reference, None
        if prepared is not None:
            self._config = prepared.config
            self._law = prepared.law
            self._supervisor = prepared.supervisor
            self._fallback = prepared.fallback
        if reference is not None:
            self._reference = reference

    # ------------------------------------------------------------------ the tick

    def tick(self, inp: TickInput) -> TickOutput:
        """One control tick: the command to send for the measured ``inp.q``.

        Raises:
            ConfigError: When no reference is given and none is set.
        """
        if self._pending_config is not None or self._pending_reference is not None:
            self._apply_pending()
        robot, config = self.robot, self._config
        t0 = time.perf_counter_ns()
        ref = inp.reference
        if ref is None:
            if self._reference is None:
                raise ConfigError("reference", None, "a reference (set_reference) or a sample")
            ref = self._reference(inp.t_s)
        t1 = time.perf_counter_ns()
        robot.update(inp.q)
        t2 = time.perf_counter_ns()
        obstacles = inp.obstacles
        distances = None
        min_dist = float("inf")
        closest = -1
        if len(obstacles):
            frames = self._distance_inputs
            # A point cloud's block summary for the influence radii: the laws and the
            # filter then scan only the blocks with a pair one can activate.
            influence = self._influence
            if influence[3] is not config.params.repulsion:
                rp = config.params.repulsion
                influence = self._influence = (rp.r0_m, rp.t_react_s, rp.r_max_m, rp)
            if frames is not None:
                distances = frame_region_distances(*frames, obstacles, influence[:3])
            else:
                a, b = robot.region_segments()
                distances = region_distances(
                    a, b, robot.region_radius_m, obstacles, influence=influence[:3]
                )
            # The closest pair (argmin finds a NaN first, as min() would return it); a
            # cloud's summary usually found it already.
            closest, j = distances.closest()
            min_dist = float(distances.dist_m[closest, j])
        t3 = time.perf_counter_ns()
        dq_prev = self._dq_prev
        # The law's deadline leaves the fallback its recent time inside the budget, so that
        # a late law and the fallback after it still end by the budget (docs/architecture.md
        # §2): without it a late tick ran the whole budget and then the fallback.
        deadline_ns = None
        if self.budget_ns is not None:
            deadline_ns = t0 + self.budget_ns - self._reserve_ns
        state = _new(TickState)
        _set(
            state,
            "__dict__",
            {
                "t_s": inp.t_s,
                "dt_s": self.dt_s,
                "q": inp.q,
                "dq_prev": dq_prev,
                "robot": robot,
                "reference": ref,
                "obstacles": obstacles,
                "distances": distances,
                "mode": config.mode,
                "q_posture": self.q_posture,
                "deadline_ns": deadline_ns,
            },
        )
        out = self._law.compute(state)
        t4 = time.perf_counter_ns()
        fallback = ""
        if self._fallback is not None:
            if out.status is not LawStatus.OK:
                fallback = f"{config.law} failed: {out.detail or out.status.value}"
            elif deadline_ns is not None and t4 > deadline_ns:
                ended, reserve = (t4 - t0) * 1e-3, self._reserve_ns * 1e-3
                fallback = (
                    f"{config.law} returned {ended:.0f} µs into the tick, past the budget "
                    f"less the fallback's {reserve:.0f} µs"
                )
            if fallback:
                self.fallbacks += 1
                out = self._fallback.compute(state)
                t_fallback = time.perf_counter_ns()
                if deadline_ns is not None:
                    self._fallback_ns.append(t_fallback - t4)
                    self._reserve_ns = statistics.median_high(self._fallback_ns)
                t4 = t_fallback
        cmd = self._supervisor.check_law(
            out,
            dq_prev=dq_prev,
            q=inp.q,
            dt_s=self.dt_s,
            min_dist_m=min_dist,
            obstacle_age_s=inp.obstacle_age_s,
            world=World(distances, obstacles, config.mode, ref),
            hold=inp.hold,
        )
        t5 = time.perf_counter_ns()
        self._dq_prev = cmd.dq
        timings = _new(TickTimings)
        _set(
            timings,
            "__dict__",
            {
                "reference_us": (t1 - t0) * 1e-3,
                "kinematics_us": (t2 - t1) * 1e-3,
                "distances_us": (t3 - t2) * 1e-3,
                "law_us": (t4 - t3) * 1e-3,
                "solve_us": out.solve_time_s * 1e6,
                "supervisor_us": (t5 - t4) * 1e-3,
                "total_us": (t5 - t0) * 1e-3,
            },
        )
        if fallback:
            cmd.events[FALLBACK] = fallback
        result = _new(TickOutput)
        _set(
            result,
            "__dict__",
            {
                "command": cmd,
                "law_output": out,
                "state": state,
                "reference": ref,
                "distances": distances,
                "min_dist_m": min_dist,
                "closest_region": closest,
                "config": config,
                "timings": timings,
                "fallback": fallback,
            },
        )
        return result


# The tick builds its frozen dataclasses (TickState, TickTimings, TickOutput) by setting
# their __dict__ at once: the same objects as their __init__ makes, without one
# object.__setattr__ per field (~2 µs a tick for the three; docs/architecture.md §2).
_new = object.__new__
_set = object.__setattr__


def config_summary(config: ControllerConfig) -> dict[str, Any]:
    """The config as flat JSON-ready values: mode, law, solver and every gain by name."""
    flat: dict[str, Any] = {
        "mode": config.mode,
        "law": config.law,
        "solver": config.solver,
        "safety_filter": config.safety_filter,
    }
    for f in dataclasses.fields(config.params):
        value = getattr(config.params, f.name)
        flat[f.name] = dataclasses.asdict(value) if dataclasses.is_dataclass(value) else value
    return flat


__all__ = [
    "CONFIG_KEYS",
    "Controller",
    "ControllerConfig",
    "PreparedConfig",
    "ReferenceFn",
    "TickInput",
    "TickOutput",
    "TickTimings",
    "config_summary",
]
