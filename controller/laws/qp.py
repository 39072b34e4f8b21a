"""The QP laws (docs/architecture.md §6): weighted ``qp`` and lexicographic ``hqp``.

Decision variable ``x = [q̇ (n); s]`` with one slack ``s ≥ 0`` shared by the
velocity-damper rows: ``−n̂ᵀJ_p q̇ − s ≤ ξ(d − d_s)/(r_eff − d_s) − n̂ᵀv_obs``.
The slack is penalised linearly and quadratically (an exact penalty: it stays at
zero whenever the damper can hold), so an obstacle too fast to flee makes the
problem degrade instead of fail, and the slack in use is reported.

Hard constraints: joint velocity bounds (speed, position with braking,
acceleration), the damper rows and, in Reduced mode, the orientation lock
``J_o q̇ = ω_d + k_o log(R_d Rᵀ)`` as an equality.

The build steps return a :class:`qpsolvers.Problem` so a tick's problem can be
saved, inspected and solved by any qpsolvers backend; the laws solve it with a
solver from :mod:`controller.solvers`, kept alive and warm-started between ticks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import qpsolvers

from controller.laws.base import Law, LawOutput, LawStatus, TickState
from controller.laws.dls import smallest_singular_value, variable_damping
from controller.params import ControlParams
from controller.solvers import DEFAULT_SOLVER, QPSolver, SolverError, make_solver
from robots import RobotModel
from tasks.base import Constraint
from tasks.ee_tracking import ee_tracking
from tasks.joint_limits import JointLimits
from tasks.orientation_lock import orientation_lock
from tasks.regularization import null_space_posture_objective, regularization_objective
from tasks.repulsion import closest_repulsion, influence_radius
from tasks.velocity_damper import DamperParams, DamperRows, velocity_damper

#: Largest slack the problem may use, m/s (a finite box keeps every backend happy).
SLACK_MAX_M_S = 10.0
#: Tolerance with which a lower HQP level keeps the optimum of the levels above.
HQP_SLACK_TOL_M_S = 1e-6
HQP_TRACKING_TOL = 1e-6


@dataclass(frozen=True)
class TickPieces:
    """The tasks of one tick, built once from one kinematic state, before any QP.

    Attributes:
        n: Number of joints.
        H_track, c_track: Tracking objective over q̇ (n, n), (n,) (orientation rows
            left out in Reduced mode, where they are a hard equality).
        J_track: Rows of the tool Jacobian that the tracking objective uses, (6|3, n).
        H_reg, c_reg: Damping, posture and smoothness, (n, n), (n,).
        damper: Velocity-damper rows (padded to a fixed count).
        lower, upper: Joint velocity bounds, (n,) rad/s.
        A_eq, b_eq: Orientation lock (Reduced mode) or None.
        dq_prev: Previous command, (n,) rad/s.
    """

    n: int
    H_track: np.ndarray
    c_track: np.ndarray
    J_track: np.ndarray
    H_reg: np.ndarray
    c_reg: np.ndarray
    damper: DamperRows
    lower: np.ndarray
    upper: np.ndarray
    A_eq: np.ndarray | None
    b_eq: np.ndarray | None
    dq_prev: np.ndarray


def damper_params_of(params: ControlParams) -> DamperParams:
    """The velocity damper's fixed parameters (rows padded to ``max_damper_rows``)."""
    return DamperParams(
        xi_m_s=params.xi_m_s,
        d_safe_m=params.d_safe_m,
        r_eff_m=params.r0_m,
        max_rows=params.max_damper_rows,
        pad=True,
    )


def build_pieces(
    state: TickState,
    params: ControlParams,
    limits: JointLimits,
    damper_params: DamperParams,
    *,
    posture_weight: float,
) -> TickPieces:
    """Build every task of the tick from the state's one kinematic update.

    Args:
        state: The tick's state (robot already updated).
        params: Gains and weights.
        limits: Joint limits for the tick's period.
        damper_params: From :func:`damper_params_of` (built once per law).
        posture_weight: Residual weight of the posture task.
    """
    robot: RobotModel = state.robot
    n = robot.nq
    w = params.qp
    J = robot.tool_jacobian()
    T = robot.T_world_tool()
    ee = ee_tracking(J, T, state.reference, params.k_e)
    reduced = state.mode == "reduced"
    q_posture = robot.q_home_rad if state.q_posture is None else state.q_posture
    obj = ee.objective(w.position, 0.0 if reduced else w.orientation)
    H_track, c_track = obj.H, obj.c
    if reduced:
        J_track = J[:3]
        lock = orientation_lock(
            J[3:], T[:3, :3], state.reference.R, state.reference.w_rad_s, params.k_o
        )
        A_eq, b_eq = lock.A, lock.b
    else:
        J_track = J
        A_eq = b_eq = None
    reg = regularization_objective(
        state.q,
        q_posture,
        state.dq_prev,
        lam=float(np.sqrt(w.damping + _task_damping(J, params))),
        smoothness_weight=float(np.sqrt(w.smoothness)),
    )
    posture = null_space_posture_objective(J, state.q, q_posture, params.k_p, posture_weight)
    H_reg = reg.H + posture.H
    c_reg = reg.c + posture.c
    if state.distances is not None and len(state.obstacles) > 0:
        r_eff = influence_radius(state.distances, state.obstacles, params.repulsion)
        damper = velocity_damper(
            state.distances,
            state.obstacles,
            robot.region_point_jacobians,
            damper_params,
            nq=n,
            r_eff_m=r_eff,
        )
        if w.repulsion > 0.0:
            rep = closest_repulsion(
                state.distances,
                state.obstacles,
                robot.region_point_jacobian,
                params.repulsion,
                r_eff_m=r_eff,
            )
            if rep is not None:
                rep_obj = rep.objective(float(np.sqrt(w.repulsion)))
                H_track = H_track + rep_obj.H
                c_track = c_track + rep_obj.c
    else:
        damper = _empty_damper(n, params.max_damper_rows)
    bounds = limits.velocity_bounds(state.q, state.dq_prev)
    return TickPieces(
        n,
        H_track,
        c_track,
        J_track,
        H_reg,
        c_reg,
        damper,
        bounds.lower,
        bounds.upper,
        A_eq,
        b_eq,
        state.dq_prev,
    )


def _task_damping(J: np.ndarray, params: ControlParams) -> float:
    """λ² of the DLS laws' variable damping for the tool Jacobian (0 away from singularities).

    The QP's counterpart of DLS damping: added to the small constant ``qp.damping``, so the
    QP tracks exactly like DLS away from singularities and is damped like DLS near one.
    """
    sigma_min = smallest_singular_value(J @ J.T)
    return variable_damping(sigma_min, params.dls.epsilon, params.dls.lambda_max)


def _empty_damper(n: int, rows: int) -> DamperRows:
    return DamperRows(
        constraint=Constraint(np.zeros((rows, n)), np.ones(rows)),
        pairs=np.zeros((0, 2), dtype=int),
        dist_m=np.zeros(0),
        r_eff_m=np.zeros(0),
    )


def _assemble(
    pieces: TickPieces,
    H_dq: np.ndarray,
    c_dq: np.ndarray,
    slack_weight: float,
    slack_linear: float,
    slack_ub: float,
    extra_G: np.ndarray | None = None,
    extra_h: np.ndarray | None = None,
) -> qpsolvers.Problem:
    """Stack q̇-space pieces into the QP over ``[q̇; s]``."""
    n = pieces.n
    P = np.zeros((n + 1, n + 1))
    P[:n, :n] = H_dq
    P[n, n] = slack_weight
    q = np.empty(n + 1)
    q[:n] = c_dq
    q[n] = slack_linear
    G_d, h_d = pieces.damper.constraint.G, pieces.damper.constraint.h
    rows = G_d.shape[0] + (0 if extra_G is None else extra_G.shape[0])
    G = np.zeros((rows, n + 1))
    G[: G_d.shape[0], :n] = G_d
    G[: G_d.shape[0], n] = -1.0
    h = np.empty(rows)
    h[: G_d.shape[0]] = h_d
    if extra_G is not None:
        G[G_d.shape[0] :, :n] = extra_G
        h[G_d.shape[0] :] = extra_h
    A = b = None
    if pieces.A_eq is not None:
        A = np.zeros((pieces.A_eq.shape[0], n + 1))
        A[:, :n] = pieces.A_eq
        b = pieces.b_eq
    lb = np.empty(n + 1)
    ub = np.empty(n + 1)
    lb[:n], ub[:n] = pieces.lower, pieces.upper
    lb[n], ub[n] = 0.0, slack_ub
    return qpsolvers.Problem(P, q, G, h, A, b, lb, ub)


def build_qp(pieces: TickPieces, params: ControlParams) -> qpsolvers.Problem:
    """The weighted law's single QP: tracking + regularisation + slack penalty."""
    w = params.qp.slack
    return _assemble(
        pieces,
        pieces.H_track + pieces.H_reg,
        pieces.c_track + pieces.c_reg,
        2 * w,
        w,
        SLACK_MAX_M_S,
    )


def build_hqp_level1(pieces: TickPieces) -> qpsolvers.Problem:
    """HQP level 1, safety: the smallest slack the hard constraints allow.

    A pull ``1e-2 ‖q̇ − q̇_prev‖²`` keeps the q̇ block strictly convex. It cannot trade
    safety for smoothness: the acceleration bounds keep every ``|q̇_i − q̇_prev,i|``
    within ``q̈_max·dt`` (0.01 rad/s at 500 Hz), so the pull costs at most ~1e-6 against
    a slack priced at 1 per m/s. Smaller pulls left the level so ill-conditioned that
    ProxQP needed tens of milliseconds on some ticks.
    """
    n = pieces.n
    eps = 1e-2
    H = np.eye(n) * (2.0 * eps)
    c = -2.0 * eps * pieces.dq_prev
    return _assemble(pieces, H, c, 2.0, 1.0, SLACK_MAX_M_S)


def build_hqp_level2(
    pieces: TickPieces, params: ControlParams, slack_opt: float
) -> qpsolvers.Problem:
    """HQP level 2, task: tracking (and the lock, hard) with the slack held at its optimum."""
    w = params.qp
    n = pieces.n
    H = pieces.H_track + np.eye(n) * (2.0 * w.damping)
    return _assemble(pieces, H, pieces.c_track, 2.0, 1.0, slack_opt + HQP_SLACK_TOL_M_S)


def build_hqp_level3(
    pieces: TickPieces, slack_opt: float, dq_task: np.ndarray
) -> qpsolvers.Problem:
    """HQP level 3, posture: regularisation while the tracked rows keep level 2's value."""
    v = pieces.J_track @ dq_task
    tol = HQP_TRACKING_TOL
    extra_G = np.vstack([pieces.J_track, -pieces.J_track])
    extra_h = np.concatenate([v + tol, -v + tol])
    return _assemble(
        pieces,
        pieces.H_reg,
        pieces.c_reg,
        2.0,
        1.0,
        slack_opt + HQP_SLACK_TOL_M_S,
        extra_G,
        extra_h,
    )


class _QpLawBase(Law):
    def __init__(
        self, robot: RobotModel, params: ControlParams, *, solver: str | None = None
    ) -> None:
        super().__init__(robot, params)
        self._solver_name = solver or DEFAULT_SOLVER
        self._limits: JointLimits | None = None
        self._limits_dt = 0.0
        self._damper_params = damper_params_of(params)
        self._posture_weight = float(np.sqrt(params.qp.posture))
        # Fail early on an unknown name, listing the installed solvers.
        self._solvers: list[QPSolver] = [make_solver(self._solver_name)]

    @property
    def solver_name(self) -> str | None:
        return self._solver_name

    def reset(self) -> None:
        for s in self._solvers:
            s.reset()

    def _solver(self, level: int) -> QPSolver:
        while len(self._solvers) <= level:
            self._solvers.append(make_solver(self._solver_name))
        return self._solvers[level]

    def limits(self, dt_s: float) -> JointLimits:
        """Joint limits for period ``dt_s`` (built once, rebuilt if the period changes)."""
        if self._limits is None or self._limits_dt != dt_s:
            r = self.robot
            self._limits = JointLimits(
                r.q_min_rad, r.q_max_rad, r.dq_max_rad_s, r.ddq_max_rad_s2, dt_s, self.params.gamma
            )
            self._limits_dt = dt_s
        return self._limits

    def pieces(self, state: TickState) -> TickPieces:
        """Every task of the tick, built once."""
        return build_pieces(
            state,
            self.params,
            self.limits(state.dt_s),
            self._damper_params,
            posture_weight=self._posture_weight,
        )

    def _failed(self, exc: SolverError, solve_time: float) -> LawOutput:
        n = self.robot.nq
        return LawOutput(
            np.full(n, np.nan),
            solve_time_s=solve_time,
            status=LawStatus.SOLVER_FAILED,
            detail=f"{self.name}/{self._solver_name}: {exc.status}",
        )


class QpLaw(_QpLawBase):
    """Law ``qp``: one weighted QP per tick."""

    name = "qp"

    def compute(self, state: TickState) -> LawOutput:
        pieces = self.pieces(state)
        problem = build_qp(pieces, self.params)
        try:
            sol = self._solver(0).solve(problem)
        except SolverError as exc:
            return self._failed(exc, 0.0)
        n = pieces.n
        return LawOutput(
            sol.x[:n].copy(),
            slack=float(max(sol.x[n], 0.0)),
            solve_time_s=sol.solve_time_s,
            info={"active_damper_rows": pieces.damper.n_active},
        )


class HqpLaw(_QpLawBase):
    """Law ``hqp``: lexicographic levels, each keeping the optimum of those above.

    1. safety: minimise the damper slack under the hard constraints;
    2. task: EE tracking (orientation lock hard in Reduced mode), slack held;
    3. posture and smoothness in what remains (skipped when the tracked rows
       leave no redundancy, e.g. a 6-DOF arm).
    """

    name = "hqp"

    def compute(self, state: TickState) -> LawOutput:
        pieces = self.pieces(state)
        n = pieces.n
        total = 0.0
        slack = 0.0
        try:
            if pieces.damper.n_active > 0:
                sol1 = self._solver(0).solve(build_hqp_level1(pieces))
                total += sol1.solve_time_s
                slack = float(max(sol1.x[n], 0.0))
            sol2 = self._solver(1).solve(build_hqp_level2(pieces, self.params, slack))
            total += sol2.solve_time_s
            dq = sol2.x[:n].copy()
            if n > pieces.J_track.shape[0] + (0 if pieces.A_eq is None else pieces.A_eq.shape[0]):
                sol3 = self._solver(2).solve(build_hqp_level3(pieces, slack, dq))
                total += sol3.solve_time_s
                dq = sol3.x[:n].copy()
        except SolverError as exc:
            return self._failed(exc, total)
        return LawOutput(
            dq, slack=slack, solve_time_s=total, info={"active_damper_rows": pieces.damper.n_active}
        )
