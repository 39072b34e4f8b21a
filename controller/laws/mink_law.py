"""Law ``mink``: the peer. mink's differential IK on a MuJoCo model of the same URDF.

Every tick:

1. the obstacle spheres are written to the MuJoCo model's mocap bodies (only the slots in
   use; unused ones are parked :data:`robots.mujoco_model.OBSTACLE_PARK_M` away when their
   number changes) and ``Configuration.update(q)`` runs MuJoCo's kinematics;
2. the ``FrameTask`` on the tool site gets its target and gain (below);
3. mink's QP, as ``mink.solve_ik(configuration, tasks, dt, solver, damping, limits=...,
   constraints=...)`` builds and solves it, with ``ConfigurationLimit``, ``VelocityLimit``
   (the robot's ``dq_max_rad_s``) and ``CollisionAvoidanceLimit`` between every robot geom
   and every obstacle geom; the same calls as ``solve_ik`` (``Configuration.check_limits``,
   ``mink.build_ik`` for the objective and equalities, each limit's
   ``compute_qp_inequalities``, ``qpsolvers.solve_problem``), with the problem handed to the
   solver in an equivalent, leaner form (below, "The QP as the solver gets it");
4. the answer is ``v = Δq/dt``, which for hinge joints is the joint velocity in rad/s;
5. ``v`` is brought into mink's own boxes, ``VelocityLimit`` and ``ConfigurationLimit``
   (``γ (q_min − q)/dt ≤ v ≤ γ (q_max − q)/dt``): an excess up to :data:`BOX_RESIDUAL_RAD`
   of displacement is the solver's residual (ProxQP stops within its tolerance on ``Δq``,
   which ``/dt`` magnifies 500-fold at 2 ms) and is clipped away; a larger one means the
   solver failed, and the tick reports ``SOLVER_FAILED``.

The robot geoms are veer's safety regions (``geometry="regions"``, the default: the same
geometry as veer's laws) or one capsule per URDF link cylinder (``geometry="links"``, the
scene mink's arm examples build); see :mod:`robots.mujoco_model`. Everything the law builds
besides mink's own calls is allocated once (tasks, limits, target buffers, the obstacle
writer), so a tick costs what mink costs plus a few array writes.

Gain mapping (CLIK equivalence). mink's task row is ``J Δq = -α e`` with ``α`` the task
``gain`` in [0, 1] (the fraction of the error removed per step) and ``Δq = q̇ dt``, so
``J q̇ = (α/dt)·(target ⊖ current)``. veer's laws command ``J q̇ = ẋ_d + k_e e``. Setting

    α = min(1, k_e·dt),   target = reference advanced along its twist by τ = dt/α

gives ``(α/dt)(e + ẋ_d τ) = k_e e + ẋ_d`` to first order: the same error dynamics
(rate k_e) and the full feed-forward. Advancing by only ``dt`` with ``α = k_e dt`` would
scale the feed-forward down by ``k_e dt`` (a lag of ``v/k_e``); ``α = 1`` with a ``dt``
advance would be a dead-beat law (gain ``1/dt``), not comparable. The advance is
``p + v τ`` and ``exp([w τ]×) R`` (world axes, as the reference twist is given).

The QP as the solver gets it. ``solve_ik`` stacks every limit's rows into ``G Δq ≤ h``:
``ConfigurationLimit`` and ``VelocityLimit`` each give ``±e_j`` rows for every joint, and
the collision limit one row per (robot geom, obstacle geom) pair, ``G = 0, h = +inf`` for
the pairs beyond the detection distance. The law hands the solver the same feasible set and
objective with two exact rewrites: the ``±e_j`` rows become bounds ``lb ≤ Δq ≤ ub`` (per
joint the tighter of the two limits), and rows with ``h = +inf`` are dropped. Measured on
this machine: near a joint limit the two parallel rows 2.6e-5 rad apart made ProxQP declare a
feasible tick primal infeasible (the iiwa's joint-limit drive in tests/test_laws_contract.py,
tick 102; with the bounds it solves it in 5 iterations), and the thousand inert rows of 64
spheres cost ProxQP ~240 µs of its ~270 per tick (DAQP ~25 of 50); the answer is the same
(DAQP to 1e-18).

Deadline. With a tick budget (``TickState.deadline_ns``), what is left of it when the solve
starts is the solver's ``time_limit`` (DAQP, OSQP; proxsuite 0.8's one-shot ``solve`` has
none); none left: no solve, ``SOLVER_FAILED`` with ``time_limit_reached``, and so is a
solve that ends without a solution past its limit. Most of mink's tick cannot be stopped:
the collision limit's Python loop over the pairs within the detection distance (1-3 ms
with 1,000 points near the arm), qpsolvers' OSQP wrapper (a new ``osqp.OSQP`` and a setup
through its Python on every call, ~600 µs here). So a tick is not started at all when
mink's ticks take more than :data:`ADMISSION_FIT` times the time left (``SOLVER_FAILED``,
``time_limit_reached``, "not started"), their time being the median thread CPU time of the
last :data:`ADMISSION_WINDOW` that ran: one that starts may still end past the budget (its
answer is then refused, the tick's fallback), by a quarter of the time it had at most when
the expectation holds; what the rule keeps out are the ticks that would take several times it.
The rule is :class:`controller.laws.admission.Admission`'s: the first
:data:`ADMISSION_LEARN` ticks always run, to learn (the first ticks are several times slower
than the next), a law held off probes one tick every :data:`ADMISSION_RETRY_S`, and without a
budget (offline runs) every tick runs.

Reduced mode (tool orientation held). The tool orientation is a hard equality, passed
through ``solve_ik(constraints=...)``: a :class:`ToolOrientationTask` (the three angular
rows of a ``FrameTask`` on the same site) with gain ``min(1, k_o dt)`` and its own target
``exp([w τ_o]×) R_d``; the ``FrameTask`` then has ``orientation_cost = 0`` (position only).
A ``FrameTask`` itself cannot be the constraint: ``constraints=`` ignores task costs, so it
would pin all six rows and leave the arm no freedom to dodge. This is the same hard lock as
veer's QP laws (docs/architecture.md §6).

Parameters taken from :class:`ControlParams` (the same numbers as veer's QP laws):
``FrameTask`` position/orientation cost = ``qp.position`` / ``qp.orientation``; the
``build_ik`` damping = ``qp.damping`` (mink's objective is veer's times dt², so the same
λ² means the same regularisation); ``ConfigurationLimit.gain`` = ``gamma`` (both are the
fraction of the distance to a joint limit allowed per step);
``CollisionAvoidanceLimit.minimum_distance_from_collisions`` = ``d_safe_m`` and
``collision_detection_distance`` = ``r0_m``. mink's own documented defaults elsewhere:
``CollisionAvoidanceLimit.gain`` 0.85, broadphase on, ``FrameTask.lm_damping`` 1.0 (as
in every mink arm example).

What mink does not model (reported, not patched): obstacles are static within a tick (no
velocity term), and its collision bound ``gain·(d − d_min)/dt`` is applied to a
displacement ``Δq``, so at control rates the row only binds once ``d ≤ d_min``: the arm
approaches at full speed and can dip below ``d_min`` by up to one tick of motion.
"""

from __future__ import annotations

import math
import time

import mink
import mujoco
import numpy as np
import qpsolvers

from controller.errors import ConfigError
from controller.laws.admission import Admission
from controller.laws.base import Law, LawOutput, LawStatus, TickState, time_left_s
from controller.params import ControlParams
from robots import RobotModel
from robots.mujoco_model import GEOMETRIES, ObstacleSlots, build_mujoco_model

__all__ = ["DEFAULT_MINK_SOLVER", "MINK_SOLVERS", "MinkLaw", "ToolOrientationTask"]

MINK_SOLVERS: tuple[str, ...] = ("daqp", "osqp", "proxqp")
"""qpsolvers backends the peer accepts (those that are installed)."""

DEFAULT_MINK_SOLVER = "daqp"

#: Tolerances handed to qpsolvers with mink's problem: OSQP's defaults let it return a
#: velocity 26 % past mink's own VelocityLimit (measured); tighter ones and polishing keep
#: it. DAQP is exact. ProxQP keeps its defaults: tighter tolerances made it return
#: velocities far past the limit on the iiwa (measured while the joint limits still reached
#: it as rows, not as bounds; the first half of the former defect D5 of the contract tests).
MINK_SOLVER_SETTINGS: dict[str, dict[str, float | bool]] = {
    "osqp": {"eps_abs": 1e-9, "eps_rel": 0.0, "polishing": True},  # OSQP 1.x names
}
"""Fastest backend for mink's problems (benchmarks/README.md: daqp beats proxqp, osqp)."""

#: Backends whose qpsolvers call takes a ``time_limit`` (s) setting.
TIME_LIMITED_SOLVERS = frozenset({"daqp", "osqp"})

#: Largest excess of mink's displacement ``Δq = v dt`` past its own velocity and
#: configuration boxes taken as the solver's residual and clipped, rad (measured: ProxQP at
#: its default tolerances, up to 9e-5 rad past the configuration box and 0.3 % past the
#: velocity box on the iiwa). Beyond it the tick is a solver failure.
BOX_RESIDUAL_RAD = 2e-4

LM_DAMPING = 1.0
"""``FrameTask.lm_damping``: the value mink's arm examples use."""

#: Ticks whose CPU time makes the expectation of the next (module docstring, "Deadline").
ADMISSION_WINDOW = 8
#: A tick starts when expected to take at most this many times the time left: with the
#: service's budget of half the period, one that overruns that much still ends by five
#: eighths of it, leaving the DLS fallback and the supervisor their time. 1.0 held ticks
#: that mostly fit off for good on the benchmark's 64-sphere scenes (their cost varies
#: along the path, and a held-off law learns nothing until its next probe). 1.5 let
#: mink at 1,000 points start, and end late, on many ticks of a quiet machine, where its
#: ticks take 1.3-1.5 times the time left: 0.8-1.1 ms of CPU with their fallback
#: (benchmarks/README.md).
ADMISSION_FIT = 1.25
#: Ticks that run whatever the time left when a law starts (the first are the slowest).
ADMISSION_LEARN = 32
#: Interval between two ticks started although they were not expected to fit, s.
ADMISSION_RETRY_S = 2.0

_MIN_RBOUND_M = 1e-6
# mink's broadphase never prunes a geom with bounding radius 0 (a point obstacle): keep it > 0.


class _BoxRows:
    """The rows ``±e_j Δq ≤ h`` of a limit's ``G``, read as bounds on ``Δq_j``.

    The row layout is found from ``G`` (rows with one entry, exactly ±1) and kept while the
    limit returns the same ``G`` (mink's joint limits return a constant one); the other rows,
    if any, stay rows.
    """

    def __init__(self) -> None:
        self._G: np.ndarray | None = None

    def _classify(self, G: np.ndarray) -> None:
        nonzero = G != 0.0
        cols = nonzero.argmax(axis=1)
        value = G[np.arange(G.shape[0]), cols]
        unit = (nonzero.sum(axis=1) == 1) & (np.abs(value) == 1.0)
        upper = unit & (value > 0.0)
        lower = unit & (value < 0.0)
        self._up = _index_pair(np.flatnonzero(upper), cols[upper])
        self._lo = _index_pair(np.flatnonzero(lower), cols[lower])
        self._other = np.flatnonzero(~unit)
        self._G = G.copy()

    def apply(
        self, G: np.ndarray, h: np.ndarray, lb: np.ndarray, ub: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """Tighten ``lb``/``ub`` by the bound rows; return the other rows (or None)."""
        if self._G is None or self._G.shape != G.shape or not np.array_equal(self._G, G):
            self._classify(G)
        rows, cols = self._up
        if isinstance(cols, slice):  # mink's joint limits: rows j, j+1, ... bound Δq_j, ...
            np.minimum(ub[cols], h[rows], out=ub[cols])
        else:
            np.minimum.at(ub, cols, h[rows])
        rows, cols = self._lo
        if isinstance(cols, slice):
            np.maximum(lb[cols], np.negative(h[rows]), out=lb[cols])
        else:
            np.maximum.at(lb, cols, -h[rows])
        if self._other.size:
            return G[self._other], h[self._other]
        return None


def _index_pair(
    rows: np.ndarray, cols: np.ndarray
) -> tuple[slice | np.ndarray, slice | np.ndarray]:
    """``(rows, cols)`` as two slices when both run consecutively upwards (then each column
    appears once), else as the index arrays."""
    if rows.size and _consecutive(rows) and _consecutive(cols):
        return slice(int(rows[0]), int(rows[-1]) + 1), slice(int(cols[0]), int(cols[-1]) + 1)
    return rows, cols


def _consecutive(index: np.ndarray) -> bool:
    return bool((np.diff(index) == 1).all())


class ToolOrientationTask(mink.Task):
    """The angular rows of a ``FrameTask``: error and Jacobian of the frame's orientation.

    mink's ``FrameTask`` error is the body twist ``log(T_bt)``; its angular part is
    ``log3(R_bt)`` and depends on orientations only, and rows 3:6 of its Jacobian only on
    the frame's angular Jacobian. Meant for ``solve_ik(constraints=[...])``.
    """

    k: int = 3

    def __init__(self, frame_name: str, frame_type: str, gain: float = 1.0) -> None:
        super().__init__(cost=np.ones(self.k), gain=gain)
        self.frame = mink.FrameTask(frame_name, frame_type, position_cost=0.0, orientation_cost=1.0)

    def set_target(self, transform_target_to_world: mink.SE3) -> None:
        """Set the target pose (only its rotation matters)."""
        self.frame.set_target(transform_target_to_world)

    def compute_error(self, configuration: mink.Configuration) -> np.ndarray:
        """(3,) orientation error, frame axes, rad."""
        return self.frame.compute_error(configuration)[3:]

    def compute_jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        """(3, nv) Jacobian of the orientation error."""
        return self.frame.compute_jacobian(configuration)[3:]


class _Advance:
    """``[quat wxyz, xyz]`` of the pose ``(exp([w τ]×) R, p + v τ)``, in buffers made once."""

    def __init__(self) -> None:
        self.out = np.empty(7)
        self._quat_R = np.empty(4)
        self._quat_w = np.empty(4)
        self._axis = np.empty(3)
        self._R = np.empty(9)

    def __call__(
        self, R: np.ndarray, p_m: np.ndarray, v_m_s: np.ndarray, w_rad_s: np.ndarray, tau_s: float
    ) -> np.ndarray:
        """(7,) the advanced pose (the returned buffer is overwritten by the next call)."""
        out = self.out
        self._R[:] = R.ravel()
        mujoco.mju_mat2Quat(self._quat_R, self._R)
        speed = math.sqrt(w_rad_s[0] ** 2 + w_rad_s[1] ** 2 + w_rad_s[2] ** 2)
        if speed * tau_s > 0.0:
            np.divide(w_rad_s, speed, out=self._axis)
            mujoco.mju_axisAngle2Quat(self._quat_w, self._axis, speed * tau_s)
            mujoco.mju_mulQuat(out[:4], self._quat_w, self._quat_R)
        else:
            out[:4] = self._quat_R
        np.multiply(v_m_s, tau_s, out=out[4:])
        out[4:] += p_m
        return out


class MinkLaw(Law):
    """Law ``mink``: mink's differential IK with collision avoidance, as the peer.

    The MuJoCo model is compiled from the robot's URDF (:func:`build_mujoco_model`) with
    ``n_obstacles`` obstacle slots; a tick with more obstacles rebuilds it with as many
    slots as needed (a one-off cost of a few ms). Unused slots are parked far away and
    add inactive rows to mink's collision limit, so size the model to the scene.

    Args:
        robot: The robot (its URDF, limits, regions and tool).
        params: Gains and thresholds (see the module docstring for what maps where).
        solver: qpsolvers backend, one of :data:`MINK_SOLVERS` (None = ``daqp``).
        n_obstacles: Obstacle slots to compile up front (>= 0).
        geometry: The robot geoms mink keeps away from the obstacles, one of
            :data:`robots.mujoco_model.GEOMETRIES`: ``"regions"`` (veer's safety regions) or
            ``"links"`` (a capsule per URDF link cylinder, as mink's examples).
        retry_s: With a tick budget, the interval between two ticks started although they
            were not expected to fit, s (> 0; module docstring, "Deadline").

    Raises:
        ConfigError: Unknown or uninstalled solver (the message lists the valid ones),
            unknown geometry, or ``k_e`` / ``k_o`` not > 0 (mink's task gain is ``k·dt``; it
            has no pure feed-forward form).
    """

    name = "mink"

    def __init__(
        self,
        robot: RobotModel,
        params: ControlParams,
        *,
        solver: str | None = None,
        n_obstacles: int = 0,
        geometry: str = "regions",
        retry_s: float = ADMISSION_RETRY_S,
    ) -> None:
        super().__init__(robot, params)
        if geometry not in GEOMETRIES:
            raise ConfigError("geometry", geometry, ", ".join(GEOMETRIES))
        self._admission = Admission(ADMISSION_WINDOW, ADMISSION_LEARN, ADMISSION_FIT, retry_s)
        self._geometry = geometry
        solver = DEFAULT_MINK_SOLVER if solver is None else solver
        valid = tuple(s for s in MINK_SOLVERS if s in qpsolvers.available_solvers)
        if solver not in valid:
            raise ConfigError("solver", solver, ", ".join(valid))
        self._solver = solver
        for key in ("k_e", "k_o"):
            if not getattr(params, key) > 0.0:
                raise ConfigError(
                    f"gains.{key}", getattr(params, key), "> 0 for law 'mink' (task gain = k·dt)"
                )
        self._position_cost = params.qp.position
        self._orientation_cost = params.qp.orientation
        self._task = mink.FrameTask(
            "tool",
            "site",
            position_cost=self._position_cost,
            orientation_cost=self._orientation_cost,
            lm_damping=LM_DAMPING,
        )
        self._lock = ToolOrientationTask("tool", "site")
        self._tasks: list[mink.Task] = [self._task]
        self._constraints: list[mink.Task] = [self._lock]
        self._advance = _Advance()
        self._advance_lock = _Advance()
        self._solver_kwargs = dict(MINK_SOLVER_SETTINGS.get(solver, {}))
        self._mode = "full"
        self._build(n_obstacles)

    # ------------------------------------------------------------------ model

    def _build(self, n_obstacles: int) -> None:
        p = self.params
        mj = build_mujoco_model(self.robot, n_obstacles, geometry=self._geometry)
        model = mj.model
        self.mujoco = mj
        self.configuration = mink.Configuration(model, self.robot.q_home_rad)
        self._slots = ObstacleSlots(mj, self.configuration.data)
        self._limits: list[mink.Limit] = [
            mink.ConfigurationLimit(model, gain=p.gamma),
            mink.VelocityLimit(
                model, dict(zip(mj.joint_names, self.robot.dq_max_rad_s, strict=True))
            ),
        ]
        self._box_rows = [_BoxRows(), _BoxRows()]  # of the two joint limits above
        self._lb = np.empty(model.nv)
        self._ub = np.empty(model.nv)
        self._radius_bound_m = np.zeros(n_obstacles)
        self._collision: mink.CollisionAvoidanceLimit | None = None
        self._make_collision_limit()

    def _make_collision_limit(self) -> None:
        """(Re)create the collision limit: it caches bounding radii when constructed."""
        mj = self.mujoco
        self._limits = self._limits[:2]
        if mj.n_obstacles == 0:
            self._collision = None
            return
        mj.model.geom_rbound[mj.obstacle_geom_ids] = np.maximum(self._radius_bound_m, _MIN_RBOUND_M)
        self._collision = mink.CollisionAvoidanceLimit(
            mj.model,
            [(list(mj.robot_geom_names), list(mj.obstacle_geom_names))],
            minimum_distance_from_collisions=self.params.d_safe_m,
            collision_detection_distance=self.params.r0_m,
        )
        self._limits.append(self._collision)

    def _set_obstacles(self, state: TickState) -> None:
        obstacles = state.obstacles
        m = len(obstacles)
        if m > self.mujoco.n_obstacles:
            self._build(m)
        self._slots.write(obstacles.position_m, obstacles.radius_m)
        # The broadphase prunes with the bounding radii cached at construction: keep
        # them >= every radius in use (exactness), rebuilding only when one grows.
        if m and (obstacles.radius_m > self._radius_bound_m[:m]).any():
            bound = self._radius_bound_m
            bound[:m] = np.maximum(bound[:m], obstacles.radius_m)
            self._make_collision_limit()

    # ------------------------------------------------------------------ law

    @property
    def solver_name(self) -> str:
        """The qpsolvers backend in use."""
        return self._solver

    @property
    def geometry(self) -> str:
        """The robot geometry of the MuJoCo model (``"regions"`` or ``"links"``)."""
        return self._geometry

    @property
    def limits(self) -> tuple[mink.Limit, ...]:
        """mink's limits of the problem: configuration, velocity, collision (if any)."""
        return tuple(self._limits)

    def problem(self, dt_s: float, constraints: list[mink.Task] | None) -> qpsolvers.Problem:
        """mink's QP in ``Δq`` at the configuration's current state, as the solver gets it:
        ``mink.build_ik``'s objective and equalities, the joint limits' ``±e_j`` rows as
        ``lb``/``ub``, and the other limits' rows with a finite ``h`` (module docstring).

        The returned bounds are buffers of the law, overwritten by the next call.
        """
        configuration = self.configuration
        base = mink.build_ik(
            configuration,
            self._tasks,
            dt_s,
            damping=self.params.qp.damping,
            limits=[],
            constraints=constraints,
        )
        lb, ub = self._lb, self._ub
        lb.fill(-np.inf)
        ub.fill(np.inf)
        G_rows: list[np.ndarray] = []
        h_rows: list[np.ndarray] = []
        for k, limit in enumerate(self._limits):
            rows = limit.compute_qp_inequalities(configuration, dt_s)
            if rows.inactive:
                continue
            if k < 2:  # ConfigurationLimit, VelocityLimit
                rest = self._box_rows[k].apply(rows.G, rows.h, lb, ub)
                if rest is None:
                    continue
                G, h = rest
            else:
                G, h = rows.G, rows.h
            keep = h != np.inf  # +inf rows constrain nothing (NaN rows are kept)
            if keep.any():
                G_rows.append(G[keep])
                h_rows.append(h[keep])
        G = h = None
        if len(G_rows) == 1:
            G, h = G_rows[0], h_rows[0]
        elif G_rows:
            G, h = np.vstack(G_rows), np.concatenate(h_rows)
        return qpsolvers.Problem(base.P, base.q, G, h, base.A, base.b, lb, ub)

    @property
    def collision_pairs(self) -> int:
        """Number of (region geom, obstacle geom) pairs mink checks each tick."""
        return 0 if self._collision is None else len(self._collision.geom_id_pairs)

    @property
    def expected_tick_s(self) -> float:
        """CPU time a tick of mink is expected to take, s (module docstring, "Deadline")."""
        return self._admission.expected_s

    @property
    def ticks_not_started(self) -> int:
        """Ticks not started for lack of time (module docstring, "Deadline")."""
        return self._admission.skipped

    def compute(self, state: TickState) -> LawOutput:
        """One tick of mink's IK; NaN velocity and a status when it finds no solution, or
        when the time left is too short to start it (module docstring, "Deadline")."""
        admission = self._admission
        left = time_left_s(state)
        now_ns = time.perf_counter_ns()
        if not admission.admits(left, now_ns):
            expected = admission.expected_s
            return LawOutput(
                dq=np.full(self.robot.nq, np.nan),
                solve_time_s=0.0,
                status=LawStatus.SOLVER_FAILED,
                detail=(
                    f"mink: time_limit_reached, not started: its ticks take ~"
                    f"{expected * 1e6:.0f} µs of CPU, {max(left, 0.0) * 1e6:.0f} µs left "
                    f"({self._solver})"
                ),
                info={"expected_tick_s": expected},
            )
        admission.started(now_ns)
        cpu_start = time.thread_time()
        out = self._compute(state)
        admission.ran(time.thread_time() - cpu_start, left)
        return out

    def _compute(self, state: TickState) -> LawOutput:
        p = self.params
        dt = state.dt_s
        self._set_obstacles(state)
        self.configuration.update(state.q)

        ref = state.reference
        gain = min(1.0, p.k_e * dt)
        task = self._task
        task.gain = gain
        task.set_target(mink.SE3(self._advance(ref.R, ref.p_m, ref.v_m_s, ref.w_rad_s, dt / gain)))
        constraints: list[mink.Task] | None = None
        if state.mode != self._mode:
            task.set_orientation_cost(0.0 if state.mode == "reduced" else self._orientation_cost)
            self._mode = state.mode
        if state.mode == "reduced":
            gain_o = min(1.0, p.k_o * dt)
            self._lock.gain = gain_o
            self._lock.set_target(
                mink.SE3(self._advance_lock(ref.R, ref.p_m, ref.v_m_s, ref.w_rad_s, dt / gain_o))
            )
            constraints = self._constraints

        start = time.perf_counter()
        self.configuration.check_limits(safety_break=False)  # as solve_ik: a warning at most
        problem = self.problem(dt, constraints)
        build_time = time.perf_counter() - start
        if not (problem.ub - problem.lb).min() >= 0.0:  # (NaN too) mink's limits conflict
            return self._failed("no solution, joint bounds cross", start, gain, build_time)
        kwargs = self._solver_kwargs
        time_limit = time_left_s(state) if self._solver in TIME_LIMITED_SOLVERS else None
        if time_limit is not None:
            if not time_limit > 0.0:
                return self._failed(
                    "time_limit_reached, no time left for the solve", start, gain, build_time
                )
            kwargs = {**kwargs, "time_limit": time_limit}
        solve_start = time.perf_counter()
        try:
            solution = qpsolvers.solve_problem(problem, solver=self._solver, **kwargs)
        except (qpsolvers.SolverError, qpsolvers.ProblemError) as exc:
            return self._failed("no solution", start, gain, build_time, type(exc).__name__)
        if not solution.found or solution.x is None:
            late = time_limit is not None and time.perf_counter() - solve_start >= time_limit
            why = "time_limit_reached, no solution within it" if late else "no solution"
            return self._failed(why, start, gain, build_time)
        v = solution.x / dt
        solve_time = time.perf_counter() - start
        info = {"task_gain": gain, "build_time_s": build_time}
        if not np.isfinite(v).all():
            return LawOutput(
                dq=v,
                solve_time_s=solve_time,
                status=LawStatus.NON_FINITE,
                detail=f"mink: non-finite velocity ({self._solver})",
                info=info,
            )
        robot = self.robot
        lower = np.maximum(-robot.dq_max_rad_s, p.gamma * (robot.q_min_rad - state.q) / dt)
        upper = np.minimum(robot.dq_max_rad_s, p.gamma * (robot.q_max_rad - state.q) / dt)
        excess = float(max((lower - v).max(), (v - upper).max(), 0.0)) * dt
        if excess > BOX_RESIDUAL_RAD:
            return LawOutput(
                dq=np.full(robot.nq, np.nan),
                solve_time_s=solve_time,
                status=LawStatus.SOLVER_FAILED,
                detail=(
                    f"mink: velocity {excess / dt:.3g} rad/s past its own limits ({self._solver})"
                ),
                info={**info, "box_excess_rad": excess},
            )
        if excess > 0.0:
            v = np.clip(v, lower, upper)
        info["box_excess_rad"] = excess
        return LawOutput(dq=v, solve_time_s=solve_time, info=info)

    def _failed(
        self, why: str, start: float, gain: float, build_time: float, error: str = ""
    ) -> LawOutput:
        """A failed tick: NaN velocity, ``SOLVER_FAILED`` and ``why`` in the detail."""
        info = {"task_gain": gain, "build_time_s": build_time}
        if error:
            info["error"] = error
        return LawOutput(
            dq=np.full(self.robot.nq, np.nan),
            solve_time_s=time.perf_counter() - start,
            status=LawStatus.SOLVER_FAILED,
            detail=f"mink: {why} ({self._solver})",
            info=info,
        )
