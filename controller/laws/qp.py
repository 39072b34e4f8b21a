"""The QP laws (docs/architecture.md §6): weighted ``qp`` and lexicographic ``hqp``.

Decision variable ``x = [q̇ (n); s]`` with one slack ``s ≥ 0`` shared by the
velocity-damper rows: ``−n̂ᵀJ_p q̇ − s ≤ ξ(d − d_s)/(r_eff − d_s) − n̂ᵀv_obs``.
The slack is penalised linearly and quadratically (an exact penalty: it stays at
zero whenever the damper can hold), so an obstacle too fast to flee makes the
problem degrade instead of fail, and the slack in use is reported.

Hard constraints: joint velocity bounds (speed, position with braking,
acceleration), the damper rows and, in Reduced mode, the orientation lock
``J_o q̇ = ω_d + k_o log(R_d Rᵀ)`` as an equality. The damper targets
``d_s + QP_DAMPER_MARGIN_M`` (see :func:`damper_params_of`).

``hqp``'s levels hold the levels above without tolerance slabs: level 2 takes level 1's
slack as data (relative tolerance, :func:`hqp_slack_tolerance`), level 3 works in the null
space of the tracked rows and the lock (:func:`hqp_level3_basis`).

The build steps return a :class:`qpsolvers.Problem` so a tick's problem can be
saved, inspected and solved by any qpsolvers backend; the laws solve it with a
solver from :mod:`controller.solvers`, kept alive and warm-started between ticks.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import daqp
import numpy as np
import qpsolvers

from controller.laws import qp_kernels
from controller.laws.base import Law, LawOutput, LawStatus, TickState, time_left_s
from controller.laws.dls import smallest_singular_value, variable_damping
from controller.params import ControlParams
from controller.solvers import DEFAULT_SOLVER, QPSolver, SolverError, make_solver
from controller.solvers.base import SolveStatus
from controller.solvers.daqp_backend import DAQPSolver, exit_status
from robots import RobotModel
from robots.errors import InputError
from tasks.base import Constraint
from tasks.ee_tracking import ee_tracking
from tasks.joint_limits import JointLimits
from tasks.kernels import kernels as task_kernels
from tasks.orientation_lock import orientation_lock
from tasks.regularization import null_space_posture_objective, regularization_objective
from tasks.repulsion import _DENSE_PAIRS, closest_repulsion, influence_radius
from tasks.velocity_damper import DamperParams, DamperRows, velocity_damper

#: Largest slack the problem may use, m/s (a finite box keeps every backend happy).
SLACK_MAX_M_S = 10.0
#: Relative tolerance with which HQP levels 2 and 3 keep level 1's slack (see
#: :func:`hqp_slack_tolerance`).
HQP_SLACK_RTOL = 1e-4
#: Weight of level 2's pull along the redundancy (see :func:`build_hqp_level2`).
HQP_LEVEL2_PULL = 1e-2
#: Room below which a level-3 row counts as tight at level 2's answer, rad/s (see
#: :func:`hqp_level3_basis`).
HQP_PIN_TOL = 1e-6
#: Weight of level 1's pull ``‖q̇ − q̇_prev‖²`` (see :func:`build_hqp_level1`).
_HQP_LEVEL1_PULL = 1e-2
#: Norm below which a level-3 row (m/rad or 1) is read as zero.
_ZERO_ROW = 1e-10
#: Backends fed from the compiled path (:class:`QpWorkspace`): every installed one; a backend
#: not listed here would get the numpy build.
_COMPILED_BACKENDS = frozenset({"daqp", "osqp", "proxqp"})
_FL_REDUCED = qp_kernels.FL_REDUCED
_FL_DENSE = qp_kernels.FL_OBSTACLES | qp_kernels.FL_STORED | qp_kernels.FL_RADIUS_DENSE
_FL_STORED = qp_kernels.FL_OBSTACLES | qp_kernels.FL_STORED
_FL_CLOUD = qp_kernels.FL_OBSTACLES
#: Margin the QP laws' velocity damper keeps outside d_s, m (see :func:`damper_params_of`).
QP_DAMPER_MARGIN_M = 1e-3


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
        H_rep, c_rep: The paper's repulsion of the closest control point as a soft task
            ``‖J_0p q̇ − ẋ_0‖²`` weighted by ``qp.null_repulsion`` (n, n), (n,); None when
            not built (no obstacle near, or a law that does not use it). hqp puts it in its
            last level, in the tracked rows' null space: the redundant arm moves away before
            the damper has to act, without touching the tool's motion.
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
    H_rep: np.ndarray | None = None
    c_rep: np.ndarray | None = None


def damper_params_of(params: ControlParams) -> DamperParams:
    """The QP laws' velocity damper parameters (rows padded to ``max_damper_rows``).

    The damper holds ``d_s + QP_DAMPER_MARGIN_M`` (1 mm): a QP law that holds its damper
    rows then keeps that margin against round-off and solver tolerances, so it is never
    stopped by the supervisor's protective stop at ``d_s`` (measured before the margin: hqp
    held 0.02999999965 m against d_s = 0.03 m and the stop fired).
    """
    return DamperParams(
        xi_m_s=params.xi_m_s,
        d_safe_m=params.d_safe_m,
        r_eff_m=params.r0_m,
        max_rows=params.max_damper_rows,
        pad=True,
        margin_m=QP_DAMPER_MARGIN_M,
    )


def build_pieces(
    state: TickState,
    params: ControlParams,
    limits: JointLimits,
    damper_params: DamperParams,
    *,
    posture_weight: float,
    null_repulsion: bool = False,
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
    H_rep = c_rep = None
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
        want_null = null_repulsion and w.null_repulsion > 0.0
        if w.repulsion > 0.0 or want_null:
            rep = closest_repulsion(
                state.distances,
                state.obstacles,
                robot.region_point_jacobian,
                params.repulsion,
                r_eff_m=r_eff,
            )
            if rep is not None and w.repulsion > 0.0:
                rep_obj = rep.objective(float(np.sqrt(w.repulsion)))
                H_track = H_track + rep_obj.H
                c_track = c_track + rep_obj.c
            if rep is not None and want_null and rep.activation > 0.0:
                null_obj = rep.objective(float(np.sqrt(w.null_repulsion)))
                H_rep, c_rep = null_obj.H, null_obj.c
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
        H_rep,
        c_rep,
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
    eps = _HQP_LEVEL1_PULL
    H = np.eye(n) * (2.0 * eps)
    c = -2.0 * eps * pieces.dq_prev
    return _assemble(pieces, H, c, 2.0, 1.0, SLACK_MAX_M_S)


def hqp_slack_tolerance(slack_opt: float, damper_params: DamperParams) -> float:
    """Relaxation with which levels 2 and 3 keep level 1's slack optimum ``s*``, m/s.

    ``HQP_SLACK_RTOL · (s* + ξ)``: relative to the slack itself and to the damper's own speed
    scale ξ (its approach speed at ``r_eff``), so it means the same on every robot and never
    falls to the solvers' round-off, where a damper row held at exactly ``h + s*`` makes the
    feasible set a point and level 2 was declared infeasible on feasible ticks. At the default
    ξ = 0.5 m/s it is 5e-5 m/s; at a resting contact it moves the damper's equilibrium
    ``tol (r_eff - d_t) / ξ`` ≈ 12 µm inside the damper's target ``d_t``, which
    ``damper_params_of``'s margin keeps 1 mm outside ``d_s``.
    """
    return HQP_SLACK_RTOL * (slack_opt + damper_params.xi_m_s)


def build_hqp_level2(
    pieces: TickPieces,
    params: ControlParams,
    slack_opt: float,
    slack_tol: float | None = None,
) -> qpsolvers.Problem:
    """HQP level 2, task: tracking (and the lock, hard) with level 1's slack fixed as data.

    Decision variable q̇ (n,) only: the damper rows become ``G_d q̇ ≤ h + s* + tol``
    (``tol`` from :func:`hqp_slack_tolerance`, or ``slack_tol``), bounds and the lock as in
    level 1. No slab, no slack variable: a well-posed QP for every backend.

    The tracking objective is flat along the redundancy N = :func:`hqp_null_basis` (only
    ``qp.damping`` = 1e-7 there: Hessian eigenvalue 2e-7 on the iiwa, against ~2 for the
    tracked rows), which left OSQP 1e-2 rad/s from the optimum, and the task-space part
    ~5e-6 off. Level 3 re-chooses the motion along N anyway, so level 2 adds a
    pull ``ε ‖Nᵀ(q̇ − q̇_prev)‖²`` with ε = ``HQP_LEVEL2_PULL`` (1e-2, as level 1's): a
    curvature of 2e-2 along N. It can only move the tracked rows where a bound couples
    them to N, by at most what it costs: the acceleration bounds keep every
    ``|q̇_i − q̇_prev,i| ≤ q̈_max·dt`` (0.01 rad/s at 500 Hz), so ≤ ~7e-6 against a tracking
    objective of order 1e-1.

    Args:
        pieces: The tick's tasks.
        params: Weights (``qp.damping``).
        slack_opt: Level 1's optimal slack ``s* ≥ 0``, m/s (0 when no damper row is real).
        slack_tol: Relaxation of the damper rows, m/s; default ``hqp_slack_tolerance(s*, ξ)``.
    """
    w = params.qp
    n = pieces.n
    if slack_tol is None:
        slack_tol = hqp_slack_tolerance(slack_opt, damper_params_of(params))
    H = pieces.H_track + np.eye(n) * (2.0 * w.damping)
    c = pieces.c_track
    N = hqp_null_basis(pieces)
    if N.shape[1]:
        NNt = N @ N.T
        H = H + (2.0 * HQP_LEVEL2_PULL) * NNt
        c = c - (2.0 * HQP_LEVEL2_PULL) * (NNt @ pieces.dq_prev)
    G_d, h_d = pieces.damper.constraint.G, pieces.damper.constraint.h
    return qpsolvers.Problem(
        H,
        c,
        G_d,
        h_d + (slack_opt + slack_tol),
        pieces.A_eq,
        pieces.b_eq,
        pieces.lower,
        pieces.upper,
    )


def hqp_null_basis(pieces: TickPieces) -> np.ndarray:
    """Orthonormal basis N (n, r) of ``null([J_track; A_eq])``, the redundancy left to level 3.

    From the SVD of the stacked rows (m, n), with numpy's rank tolerance
    ``max(m, n) · eps · σ_max``: r = n − rank, 0 on a 6-DOF arm away from exact singularities
    (then level 3 is skipped), 1 on the 7-DOF iiwa (Full mode: 6 tool rows; Reduced: 3 + 3).
    """
    M = pieces.J_track if pieces.A_eq is None else np.vstack([pieces.J_track, pieces.A_eq])
    _, sigma, Vt = np.linalg.svd(M, full_matrices=True)
    tol = max(M.shape) * np.finfo(float).eps * (float(sigma[0]) if sigma.size else 0.0)
    rank = int(np.count_nonzero(sigma > tol))
    return Vt[rank:].T.copy()


def _level3_rows(
    pieces: TickPieces,
    slack_opt: float,
    dq_task: np.ndarray,
    basis: np.ndarray,
    slack_tol: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Level 3's inequalities ``G z ≤ h`` over z, (m, r) and (m,), right sides floored at 0.

    Rows that N maps to (numerically) zero are written ``0 z ≤ 1``, like the damper's padding:
    e.g. a damper row on the tool point lies in the tracked rows' span, so ``G_d N`` is
    ~1e-16 with its right side at 0, a row that ProxQP's equilibration blows up into a
    spurious bound (measured: declared primal infeasible).
    """
    N = basis
    G_d, h_d = pieces.damper.constraint.G, pieces.damper.constraint.h
    G = np.vstack([G_d @ N, N, -N])
    h = np.concatenate(
        [
            h_d + (slack_opt + slack_tol) - G_d @ dq_task,
            pieces.upper - dq_task,
            dq_task - pieces.lower,
        ]
    )
    np.maximum(h, 0.0, out=h)
    null_rows = np.linalg.norm(G, axis=1) <= _ZERO_ROW
    G[null_rows] = 0.0
    h[null_rows] = 1.0
    return G, h


def hqp_level3_basis(
    pieces: TickPieces, slack_opt: float, dq_task: np.ndarray, slack_tol: float
) -> np.ndarray:
    """Basis (n, r') of the motions left to level 3: :func:`hqp_null_basis` minus pinned ones.

    Level 2's optimum often sits on a vertex of the box (e.g. a joint braking at its
    position limit, where the acceleration window closes its box to a point): two of level
    3's rows are then tight at z = 0 with opposite normals, and the direction they share
    has no room left (a feasible set of zero width there, which ProxQP declared primal
    infeasible or hit max_iter on, and OSQP converges on only slowly). Such directions are
    removed from the basis, so level 3 works on a feasible set with a non-empty interior.
    A row is tight when its room ``h_i / ‖G_i‖`` is at most ``HQP_PIN_TOL`` (rad/s along z);
    opposite means ``u_i · u_j ≤ −1 + 1e-9`` for the unit normals. With one redundant DOF
    (the iiwa) this detects every pinned case; with r ≥ 2 a point pinned by three or more
    rows that are not pairwise opposite is left to the solver.

    Returns:
        (n, r') orthonormal columns, r' ≤ r; r' = 0 when level 3 has nothing to do.
    """
    N = hqp_null_basis(pieces)
    if N.shape[1] == 0:
        return N
    G, h = _level3_rows(pieces, slack_opt, dq_task, N, slack_tol)
    norms = np.linalg.norm(G, axis=1)
    tight = (norms > 1e-12) & (h <= HQP_PIN_TOL * norms)
    if np.count_nonzero(tight) < 2:
        return N
    U = G[tight] / norms[tight, None]
    opposite = (U @ U.T) <= -1.0 + 1e-9
    pinned = U[np.any(opposite, axis=1)]
    if pinned.shape[0] == 0:
        return N
    _, sigma, Vt = np.linalg.svd(pinned, full_matrices=True)
    rank = int(np.count_nonzero(sigma > 1e-6))
    return N @ Vt[rank:].T


def build_hqp_level3(
    pieces: TickPieces,
    slack_opt: float,
    dq_task: np.ndarray,
    basis: np.ndarray,
    slack_tol: float,
) -> qpsolvers.Problem:
    """HQP level 3, posture: regularisation in the null space of the levels above.

    ``q̇ = q̇_task + N z`` with N = :func:`hqp_level3_basis` (n, r): the tracked rows and
    the lock keep level 2's values exactly, by construction, with no slab. Decision variable
    z (r,); the caller maps back ``q̇ = dq_task + basis @ z``. The objective, H_reg's
    ``½ q̇ᵀH q̇ + cᵀq̇`` at ``q̇_task + N z``, is scaled to a unit largest diagonal (same
    minimiser). Every inequality is mapped through N and written relative to ``q̇_task``:

        damper  G_d N z ≤ h_d + s* + tol − G_d q̇_task
        bounds  N z ≤ ub − q̇_task,   −N z ≤ q̇_task − lb

    each right side floored at 0, so z = 0 (level 2's answer) is always feasible: a
    backend that met a bound of level 2 only to its tolerance cannot make level 3
    infeasible, and level 3 never moves a row further past its bound than level 2 did.

    Args:
        pieces: The tick's tasks.
        slack_opt: Level 1's slack ``s*``, m/s.
        dq_task: Level 2's solution, (n,) rad/s.
        basis: N, (n, r) with r ≥ 1, orthonormal columns in ``null([J_track; A_eq])``.
        slack_tol: The damper rows' relaxation used at level 2, m/s.
    """
    N = basis
    H_obj, c_obj = pieces.H_reg, pieces.c_reg
    if pieces.H_rep is not None:
        H_obj = H_obj + pieces.H_rep
        c_obj = c_obj + pieces.c_rep
    H = N.T @ H_obj @ N
    c = N.T @ (H_obj @ dq_task + c_obj)
    # Unit curvature: the regulariser's is ~2e-2 along the null space, so a backend's
    # absolute stationarity tolerance (OSQP: 1e-6) meant z up to 5e-5 rad/s off.
    scale = 1.0 / float(np.max(np.diag(H)))
    G, h = _level3_rows(pieces, slack_opt, dq_task, N, slack_tol)
    return qpsolvers.Problem(H * scale, c * scale, G, h)


class QpWorkspace:
    """The compiled hot path of the QP laws: buffers allocated once per robot and row cap.

    One tick: :meth:`prepare` fills the objective pieces, the damper rows and the joint
    bounds from the state (:mod:`controller.laws.qp_kernels`, :mod:`tasks.kernels`; the same
    values as :func:`build_pieces`), then :meth:`assemble_qp` / :meth:`assemble_level1` /
    :meth:`assemble_level2` / :meth:`level3` write each QP in DAQP's layout, which
    :meth:`solve_daqp` hands to ``daqp.solve`` as it is, or :meth:`problem` wraps (views, no
    copy) in a :class:`qpsolvers.Problem` for the other backends.

    Attributes (after :meth:`prepare`): ``Ht, ct`` tracking (n, n), (n,); ``Hr, cr``
    regularisers + posture; ``A_eq, b_eq`` the lock (3, n), (3,), ``n_eq`` 3 in Reduced mode
    else 0; ``G, h`` damper rows (R, n), (R,) padded; ``p`` real rows; ``lower, upper`` (n,)
    bounds; ``r_eff`` (K, M) influence radii or None (no obstacles, or a point cloud with its
    block summary: its radii are then written for the summary's counted blocks only);
    ``rep`` the closest repulsion or None.
    """

    def __init__(self, robot: RobotModel, params: ControlParams, damper: DamperParams) -> None:
        n = robot.nq
        rows = int(damper.max_rows)
        self.n, self.rows = n, rows
        self.params = params
        self.damper_params = damper
        w = params.qp
        kn = qp_kernels
        jac_in = robot.point_jacobian_inputs()
        e_count = int(jac_in.frame_ids.shape[0])
        k_regions = int(jac_in.ia.shape[0])
        self._kn = kn.kernels()
        self._tk = task_kernels()
        self._prepare = self._kn.prepare
        # One float64 workspace (qp_kernels.layout) holds every buffer, one int64 workspace
        # the indices and one intc array the levels' senses: the fused kernels take three
        # arguments where the buffers were dozens; the attributes below are views of them.
        o = [int(x) for x in kn.layout(n, e_count, rows)]
        fw = self._fw = np.zeros(o[-1])
        self._prm = prm = fw[o[0] : o[1]]
        rp = params.repulsion
        values = {
            "k_e": params.k_e, "k_o": params.k_o, "w_pos": w.position, "w_ori": w.orientation,
            "damping": w.damping, "smooth_w": math.sqrt(w.smoothness),
            "epsilon": params.dls.epsilon, "lambda_max": params.dls.lambda_max,
            "k_p": params.k_p, "posture_w": math.sqrt(w.posture),
        }  # fmt: skip
        for name, value in values.items():
            prm[kn.PRM[name]] = float(value)
        scalars = {
            kn.S_XI: damper.xi_m_s, kn.S_D_T: damper.d_target_m, kn.S_R0: rp.r0_m,
            kn.S_T_REACT: rp.t_react_s, kn.S_R_MAX: rp.r_max_m, kn.S_D_CRIT: rp.d_crit_m,
            kn.S_V_REP: rp.v_rep_m_s, kn.S_NULL_W: math.sqrt(w.null_repulsion),
            kn.S_SLACK_W: 2 * w.slack, kn.S_SLACK_L: w.slack, kn.S_SLACK_MAX: SLACK_MAX_M_S,
            kn.S_PULL1: _HQP_LEVEL1_PULL, kn.S_RTOL: HQP_SLACK_RTOL, kn.S_DAMPING: w.damping,
            kn.S_PULL2: HQP_LEVEL2_PULL, kn.S_ZERO_ROW: _ZERO_ROW, kn.S_PIN_TOL: HQP_PIN_TOL,
        }  # fmt: skip
        for slot, value in scalars.items():
            prm[slot] = float(value)
        self._reduced_at = kn.PRM["reduced"]
        self._lim = fw[o[1] : o[2]].reshape(4, n)
        fw[o[2] : o[3]] = np.asarray(jac_in.support, dtype=np.float64).ravel()
        self._limits_key: JointLimits | None = None
        # The objective's buffers, and level 1's (qp's) over [q̇; s]: packs
        # (qp_kernels._unpack_obj / _unpack_qp) that one kernel call fills.
        nn = n * n
        self._obj = fw[o[3] : o[4]]
        q = np.cumsum([0, nn, n, nn, n, 3 * n, 3])
        self.Ht = self._obj[q[0] : q[1]].reshape(n, n)
        self.ct = self._obj[q[1] : q[2]]
        self.Hr = self._obj[q[2] : q[3]].reshape(n, n)
        self.cr = self._obj[q[3] : q[4]]
        self.A_eq = self._obj[q[4] : q[5]].reshape(3, n)
        self.b_eq = self._obj[q[5] : q[6]]
        self.n_eq = 0
        self.G, self.h = fw[o[5] : o[6]].reshape(rows, n), fw[o[6] : o[7]]
        self.h[:] = 1.0
        self.p = 0
        self.lower, self.upper = fw[o[7] : o[8]], fw[o[8] : o[9]]
        self._d_rows = fw[o[9] : o[9] + rows]
        self._r_rows = fw[o[9] + rows : o[9] + 2 * rows]
        self._t_rows = fw[o[9] + 2 * rows : o[10]]
        self._normals = fw[o[10] : o[11]].reshape(rows, 3)
        self.rep_jacobian = fw[o[12] : o[13]].reshape(3, n)
        self.rep_normal = fw[o[13] : o[14]]
        self._H_obj, self._c_obj = fw[o[14] : o[15]].reshape(n, n), fw[o[15] : o[16]]
        self._H1 = fw[o[18] : o[19]].reshape(n, n)
        self._H1[...] = np.eye(n) * (2.0 * _HQP_LEVEL1_PULL)
        self._c1 = fw[o[19] : o[20]]
        self._zero_H, self._zero_c = fw[o[20] : o[21]].reshape(n, n), fw[o[21] : o[22]]
        # indices: head, ia, ib, frame ids, kk, jj, flat
        iw = self._iw = np.zeros(kn.I_HEAD + 2 * k_regions + e_count + 3 * rows, dtype=np.int64)
        iw[kn.I_N], iw[kn.I_E], iw[kn.I_K], iw[kn.I_ROWS] = n, e_count, k_regions, rows
        b = kn.I_HEAD
        iw[b : b + k_regions] = jac_in.ia
        iw[b + k_regions : b + 2 * k_regions] = jac_in.ib
        iw[b + 2 * k_regions : b + 2 * k_regions + e_count] = jac_in.frame_ids
        b += 2 * k_regions + e_count
        self._kk, self._jj, self._flat = (
            iw[b : b + rows],
            iw[b + rows : b + 2 * rows],
            iw[b + 2 * rows : b + 3 * rows],
        )
        self._J_world = jac_in.J_world
        self.r_eff: np.ndarray | None = None
        self._r_buf = np.zeros((1, 1))
        self.rep = None
        self.rep_speed = 0.0
        self._k1, self._j1 = np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int64)
        self._n1 = np.zeros((1, 3))
        self._null_weight = math.sqrt(params.qp.null_repulsion)
        # level 1 (and qp) over [q̇; s]: n+1 simple bounds, R damper rows, 3 equalities
        v, c, m = n + 1, rows + 3, n + 1 + rows + 3
        self._qpb = fw[o[4] : o[5]]
        q = np.cumsum([0, v * v, v, c * v, m, m])
        self.H = self._qpb[q[0] : q[1]].reshape(v, v)
        self.f = self._qpb[q[1] : q[2]]
        self.C = self._qpb[q[2] : q[3]].reshape(c, v)
        self.bupper = self._qpb[q[3] : q[4]]
        self.blower = self._qpb[q[4] : q[5]]
        m2 = n + rows + 3
        m3 = rows + 2 * n
        self._sense_all = np.zeros(m + m2 + m3, dtype=np.intc)
        self.sense = self._sense_all[:m]
        # level 2 over q̇
        self._l2 = fw[o[22] : o[23]]
        q = np.cumsum([0, nn, n, c * n, m2, m2])
        self.H2 = self._l2[q[0] : q[1]].reshape(n, n)
        self.f2 = self._l2[q[1] : q[2]]
        self.C2 = self._l2[q[2] : q[3]].reshape(c, n)
        self.bupper2, self.blower2 = self._l2[q[3] : q[4]], self._l2[q[4] : q[5]]
        self.sense2 = self._sense_all[m : m + m2]
        self.N0, self.N = fw[o[23] : o[24]].reshape(n, n), fw[o[24] : o[25]].reshape(n, n)
        # level 3 over z (r ≤ n): rows [G_d N; N; −N]
        self._H3f, self.f3 = fw[o[25] : o[26]], fw[o[26] : o[27]]
        self._G3f, self.h3 = fw[o[27] : o[28]], fw[o[28] : o[29]]
        self._dq_task = fw[o[29] : o[30]]
        self._blower3 = np.full(m3, -qp_kernels._INF)
        self._sense3 = self._sense_all[m + m2 :]
        # daqp.solve's arguments for levels 1 and 2, per equality count (views, made once)
        self._daqp_args: tuple[dict[int, tuple], dict[int, tuple]] = ({}, {})
        for e in (0, 3):
            m = n + 1 + rows + e
            self._daqp_args[0][e] = (
                self.H, self.f, self.C[: rows + e], self.bupper[:m], self.blower[:m],
                self.sense[:m],
            )  # fmt: skip
            m = n + rows + e
            self._daqp_args[1][e] = (
                self.H2, self.f2, self.C2[: rows + e], self.bupper2[:m], self.blower2[:m],
                self.sense2[:m],
            )  # fmt: skip
        self._daqp3: dict[int, tuple] = {}
        self._models: dict[int, daqp.Model] = {}
        self._time_limited = False  # a model in _models has a DAQP time_limit set
        self.finite = True
        self.need_level1 = False
        self._zero_x = np.zeros(n + 1)  # level 1's answer when solved in the kernel (s* = 0)
        self._none = np.zeros(n + 1)
        self._no_km, self._no_3km, self._no_k3 = (
            np.zeros((1, 1)),
            np.zeros((3, 1, 1)),
            np.zeros((1, 3)),
        )
        self._no_near = np.zeros((1, 0), dtype=np.int64)  # no cloud summary
        self._warm(robot)

    def _warm(self, robot: RobotModel) -> None:
        """Run the fused kernels once on the tick's usual types, here rather than in the
        first tick: the robot's own arrays, C-contiguous writable vectors (a read-only
        posture and tool Jacobian), C-contiguous distances. Under numba's JIT this compiles
        them (another type compiles once more when it first comes, cached on disk), and the
        ahead-of-time build learns these layouts from it (robots.aot)."""
        n, kn = self.n, self._kn
        ro = np.zeros((6, n))
        ro.setflags(write=False)
        post = np.zeros(n)
        post.setflags(write=False)
        v3, m33, m44 = np.zeros(3), np.eye(3), np.eye(4)
        km, k3 = np.zeros((1, 1)), np.zeros((1, 3))
        kn.prepare(
            self._fw, self._iw, self._sense_all, ro, m44, v3, m33, v3, v3, np.zeros(n), post,
            np.zeros(n), self._J_world, robot.point_jacobian_positions(), km, km,
            np.zeros((3, 1, 1)), k3, k3, k3, k3, km, self._no_near, 0,
        )  # fmt: skip
        kn.level2_fused(self._fw, self._iw, self._sense_all, self._none)
        kn.level3_fused(self._fw, self._iw, self._none)
        kn.command(self._fw, self._iw, self._none, np.zeros(n))
        self._iw[qp_kernels.I_P] = self._iw[qp_kernels.I_R0] = self._iw[qp_kernels.I_R] = 0
        self.G[:] = 0.0
        self.h[:] = 1.0

    def _set_limits(self, limits: JointLimits) -> None:
        self._lim[...] = (
            limits.q_min_rad, limits.q_max_rad, limits.dq_max_rad_s, limits.ddq_max_rad_s2,
        )  # fmt: skip
        prm = self._prm
        prm[qp_kernels.S_K_POS] = limits.gamma / limits.dt_s
        prm[qp_kernels.S_DT] = float(limits.dt_s)
        prm[qp_kernels.S_BRAKING] = 1.0 if limits.braking else 0.0
        self._limits_key = limits

    def run(self, state: TickState, limits: JointLimits, flags: int) -> int:
        """``qp_kernels._prepare`` on the tick: every piece into the buffers (and with
        ``FL_QP`` / ``FL_HQP`` the first QP); returns its code (0: go on), sets ``p``."""
        if limits is not self._limits_key:
            self._set_limits(limits)
        robot = state.robot
        distances = state.distances
        ref = state.reference
        if state.mode == "reduced":
            flags |= _FL_REDUCED
            self.n_eq = 3
        else:
            self.n_eq = 0
        if distances is not None:
            dist = distances.dist_m
            n3, seg_a, seg_ab, po = self._no_3km, self._no_k3, self._no_k3, self._no_k3
            # tasks.repulsion.influence_radius' cases, and the normals the damper reads
            if dist.size <= _DENSE_PAIRS:
                flags |= _FL_DENSE
                n3 = distances._normals3()
            elif distances.has_stored_normals():
                flags |= _FL_STORED
                n3 = distances._normals3()
            else:
                flags |= _FL_CLOUD
                seg_a, seg_ab, po = distances._seg_a, distances._seg_ab, distances._obstacle_m
            prm = self._prm
            near = distances.near_blocks(
                prm[qp_kernels.S_R0], prm[qp_kernels.S_T_REACT], prm[qp_kernels.S_R_MAX]
            )
            r = self._r_buf
            if r.shape != dist.shape:
                r = self._r_buf = np.zeros(dist.shape)
            # a summarised cloud's radii are written for its counted blocks only
            self.r_eff = r if near is None else None
            if near is None:
                near = self._no_near
            ret = self._prepare(
                self._fw, self._iw, self._sense_all, robot.tool_jacobian(),
                robot.T_world_tool(), ref.p_m, ref.R, ref.v_m_s, ref.w_rad_s, state.q,
                robot.q_home_rad if state.q_posture is None else state.q_posture,
                state.dq_prev, self._J_world, robot.point_jacobian_positions(), dist,
                distances.t, n3, seg_a, seg_ab, po, state.obstacles.velocity_m_s, r, near, flags,
            )  # fmt: skip
        else:
            self.r_eff = None
            km, k3 = self._no_km, self._no_k3
            ret = self._prepare(
                self._fw, self._iw, self._sense_all, robot.tool_jacobian(),
                robot.T_world_tool(), ref.p_m, ref.R, ref.v_m_s, ref.w_rad_s, state.q,
                robot.q_home_rad if state.q_posture is None else state.q_posture,
                state.dq_prev, self._J_world, robot.point_jacobian_positions(), km, km,
                self._no_3km, k3, k3, k3, k3, km, self._no_near, flags,
            )  # fmt: skip
        self.p = ret >> 4
        self.need_level1 = (ret & 8) != 0
        return ret & 7

    def raise_code(self, code: int, solver: str) -> None:
        """The error of a non-zero code of the fused kernels (off the hot path)."""
        kn = qp_kernels
        if code == kn.CODE_NAN_STATE:
            raise InputError("JointLimits.velocity_bounds_into: q or dq_prev holds NaN")
        if code == kn.CODE_BAD_T:
            raise InputError("t must be in [0, 1]")
        if code == kn.CODE_BAD_SHAPE:
            raise InputError(
                f"QP law: the state does not fit {self.n} joints and "
                f"{int(self._iw[kn.I_K])} regions"
            )
        self.finite = code != 1
        self._check(code, solver)

    def prepare(
        self,
        state: TickState,
        limits: JointLimits,
        *,
        null_repulsion: bool,
        fused_qp: str = "",
    ) -> None:
        """Every piece of the tick into the buffers (see :func:`build_pieces`).

        With ``fused_qp`` (the solver's name) the qp law's QP is assembled in the same kernel
        call (as :meth:`assemble_qp`, raising its SolverError).
        """
        kn = qp_kernels
        w = self.params.qp
        flags = kn.FL_QP if fused_qp else (kn.FL_HQP if null_repulsion else 0)
        code = self.run(state, limits, flags)
        self.J = state.robot.tool_jacobian()
        self.rep_speed = float(self._prm[kn.S_REP_SPEED])
        self.finite = code != 1
        if not null_repulsion:
            self.rep_speed = 0.0
        self.rep = None
        if w.repulsion > 0.0 and state.distances is not None:
            self.rep = closest_repulsion(
                state.distances, state.obstacles, state.robot.region_point_jacobian,
                self.params.repulsion, r_eff_m=self.r_eff,
            )  # fmt: skip
        if code > 2 or (fused_qp and code and self.rep is None):
            self.raise_code(code, fused_qp or "daqp")
        if self.rep is not None:
            self._add_soft_repulsion()
            if fused_qp:  # H_track changed: assemble again
                self.assemble_qp(fused_qp)

    def _add_soft_repulsion(self) -> None:
        rep_obj = self.rep.objective(float(np.sqrt(self.params.qp.repulsion)))
        self.Ht += rep_obj.H
        self.ct += rep_obj.c

    def _check(self, code: int, solver: str) -> None:
        if code == 0 and self.finite:
            return
        status = SolveStatus.PRIMAL_INFEASIBLE if code == 2 else SolveStatus.NON_FINITE_INPUT
        raise SolverError(solver, status, self.problem(1), "non-finite or crossed data")

    def assemble_qp(self, solver: str) -> None:
        """:func:`build_qp` into H, f, C, bupper, blower, sense."""
        w = self.params.qp.slack
        code = self._kn.assemble(
            self.Ht, self.ct, self.Hr, self.cr, self.G, self.h, self.lower, self.upper,
            self.A_eq, self.b_eq, self.n_eq, 2 * w, w, SLACK_MAX_M_S,
            self.H, self.f, self.C, self.bupper, self.blower, self.sense,
        )  # fmt: skip
        self._check(code, solver)

    def assemble_level1(self, solver: str, dq_prev: np.ndarray) -> None:
        """:func:`build_hqp_level1` into the same buffers."""
        np.multiply(dq_prev, -2.0 * _HQP_LEVEL1_PULL, out=self._c1)
        code = self._kn.assemble(
            self._H1, self._c1, self._zero_H, self._zero_c, self.G, self.h, self.lower,
            self.upper, self.A_eq, self.b_eq, self.n_eq, 2.0, 1.0, SLACK_MAX_M_S,
            self.H, self.f, self.C, self.bupper, self.blower, self.sense,
        )  # fmt: skip
        self._check(code, solver)

    def null_basis(self) -> int:
        """:func:`hqp_null_basis` of ``[J_track; A_eq]`` (the tool Jacobian, rows in the same
        order in both modes) into N0[:, :r]; returns r."""
        return int(self._kn.hqp_null(self.J, self.N0))

    def assemble_level2(self, solver: str, r: int, shift: float, dq_prev: np.ndarray) -> None:
        """:func:`build_hqp_level2` (damper rows ``≤ h + shift``) into H2, f2, C2, ..."""
        code = self._kn.assemble_level2(
            self.Ht, self.ct, self.N0, r, self.params.qp.damping, HQP_LEVEL2_PULL, dq_prev,
            self.G, self.h, shift, self.lower, self.upper, self.A_eq, self.b_eq, self.n_eq,
            self.H2, self.f2, self.C2, self.bupper2, self.blower2, self.sense2,
        )  # fmt: skip
        self._check(code, solver)

    def level3(self, r0: int, shift: float, dq_task: np.ndarray) -> tuple[int, int]:
        """:func:`hqp_level3_basis` and :func:`build_hqp_level3` into N, f3, h3 and the packed
        H3, G3 (objective: the regularisers + the null repulsion that :meth:`prepare` put in
        H_obj, c_obj); returns (r, m): the basis' columns (0: skip the level) and the rows."""
        r = self._kn.level3(
            self.G, self.h, shift, dq_task, self.N0, r0, self.lower, self.upper, self._H_obj,
            self._c_obj, _ZERO_ROW, HQP_PIN_TOL, self.N, self._H3f, self.f3, self._G3f, self.h3,
        )  # fmt: skip
        return int(r), self.rows + 2 * self.n

    def problem(self, level: int, r: int = 0) -> qpsolvers.Problem:
        """The buffers of ``level`` (1: qp / level 1, 2, 3) as a :class:`qpsolvers.Problem`
        (views into the buffers, valid until the next assembly)."""
        n, rows, e = self.n, self.rows, self.n_eq
        if level == 1:
            ms = n + 1
            A = self.C[rows : rows + e] if e else None
            b = self.bupper[ms + rows : ms + rows + e] if e else None
            return qpsolvers.Problem(
                self.H, self.f, self.C[:rows], self.bupper[ms : ms + rows], A, b,
                self.blower[:ms], self.bupper[:ms],
            )  # fmt: skip
        if level == 2:
            A = self.C2[rows : rows + e] if e else None
            b = self.bupper2[n + rows : n + rows + e] if e else None
            return qpsolvers.Problem(
                self.H2, self.f2, self.C2[:rows], self.bupper2[n : n + rows], A, b,
                self.blower2[:n], self.bupper2[:n],
            )  # fmt: skip
        m = rows + 2 * n
        return qpsolvers.Problem(
            self._H3f[: r * r].reshape(r, r), self.f3[:r], self._G3f[: m * r].reshape(m, r),
            self.h3[:m],
        )  # fmt: skip

    def solve_warm(
        self, level: int, settings: dict[str, Any], time_limit_s: float | None = None
    ) -> np.ndarray:
        """Levels 1 (qp) and 2 on a ``daqp.Model`` kept per level and equality count: its
        workspace is reused and its working set warm-starts the solve (as the daqp backend
        does); the optimum is the same, the update a microsecond cheaper than ``daqp.solve``'s
        setup. ``time_limit_s`` (None: none) is DAQP's ``time_limit`` for the solve.
        Returns x.

        Raises:
            SolverError: DAQP did not return EXIT_OPTIMAL with a finite x (status
                ``time_limit_reached`` when the limit was not > 0 or DAQP stopped at it).
        """
        if time_limit_s is not None and not time_limit_s > 0.0:
            raise _no_time_left(self.problem(level))
        key = 2 * self.n_eq + level
        model = self._models.get(key)
        H, f, C, bupper, blower, sense = self._daqp_args[level - 1][self.n_eq]
        if model is None:
            model = daqp.Model()
            model.settings = settings
            exitflag, _ = model.setup(H, f, C, bupper, blower, sense.copy())
            self._models[key] = model
        else:
            exitflag = model.update(H=H, f=f, A=C, bupper=bupper, blower=blower)
        if time_limit_s is not None:
            model.settings = {"time_limit": time_limit_s}  # the other settings stay
            self._time_limited = True
        elif self._time_limited:  # a solve without a limit after some with one
            for m in self._models.values():
                m.settings = {"time_limit": 0.0}
            self._time_limited = False
        if exitflag >= 0:
            x, _, exitflag, _ = model.solve()
        if exitflag != 1:
            del self._models[key]  # set up afresh on the next tick
            status, detail = exit_status(int(exitflag))
            raise SolverError(DAQPSolver.name, status, self.problem(level), detail)
        if not math.isfinite(x.dot(x)):
            raise SolverError(
                DAQPSolver.name, SolveStatus.NON_FINITE_RESULT, self.problem(level),
                "solver reported success",
            )  # fmt: skip
        return x

    def solve_daqp(
        self, level: int, settings: dict[str, Any], r: int = 0, time_limit_s: float | None = None
    ) -> np.ndarray:
        """``daqp.solve`` on the buffers of ``level``, within ``time_limit_s`` (DAQP's
        ``time_limit``; None: none); returns x.

        Raises:
            SolverError: DAQP did not return EXIT_OPTIMAL with a finite x (status
                ``time_limit_reached`` when the limit was not > 0 or DAQP stopped at it).
        """
        if time_limit_s is not None:
            if not time_limit_s > 0.0:
                raise _no_time_left(self.problem(level, r))
            settings = {**settings, "time_limit": time_limit_s}
        if level < 3:
            args = self._daqp_args[level - 1][self.n_eq]
        else:
            self._sense3[:] = 0
            args = self._daqp3.get(r)
            if args is None:
                args = self._daqp3[r] = (
                    self._H3f[: r * r].reshape(r, r), self.f3[:r],
                    self._G3f[: self.h3.shape[0] * r].reshape(-1, r), self.h3, self._blower3,
                    self._sense3,
                )  # fmt: skip
        x, _, exitflag, _ = daqp.solve(*args, **settings)
        if exitflag != 1:
            status, detail = exit_status(int(exitflag))
            raise SolverError(DAQPSolver.name, status, self.problem(level, r), detail)
        if not math.isfinite(x.dot(x)):
            raise SolverError(
                DAQPSolver.name, SolveStatus.NON_FINITE_RESULT, self.problem(level, r),
                "solver reported success",
            )  # fmt: skip
        return x


def _no_time_left(problem: qpsolvers.Problem) -> SolverError:
    """The error of a solve that had no time left to start (the tick's budget was spent)."""
    return SolverError(
        DAQPSolver.name, SolveStatus.TIME_LIMIT_REACHED, problem, "no time left to start"
    )


_new = object.__new__
_set = object.__setattr__
#: LawOutput's fields and defaults (a template: the fast paths build it without the frozen
#: dataclass' per-field setattr).
_OUTPUT_DEFAULTS = dict(LawOutput(np.zeros(0)).__dict__)


def _law_output(dq: np.ndarray, slack: float, solve_time_s: float, info: dict) -> LawOutput:
    """``LawOutput(dq, slack=..., solve_time_s=..., info=...)``, status OK (the same object)."""
    out = _new(LawOutput)
    d = _OUTPUT_DEFAULTS.copy()
    d["dq"] = dq
    d["slack"] = slack
    d["solve_time_s"] = solve_time_s
    d["info"] = info
    _set(out, "__dict__", d)
    return out


class _QpLawBase(Law):
    #: Build the null-space repulsion task (hqp's last level uses it).
    _null_repulsion = False

    def __init__(
        self,
        robot: RobotModel,
        params: ControlParams,
        *,
        solver: str | None = None,
        compiled: bool = True,
        solver_settings: dict[str, Any] | None = None,
    ) -> None:
        """Args: robot, params, solver (None: the default backend); ``compiled=False`` runs
        the numpy build steps (:func:`build_pieces`, ...) and the solver wrapper on every
        tick instead of the compiled path (:class:`QpWorkspace`): the reference;
        ``solver_settings``: native settings of the backend (:func:`make_solver`; None: its
        defaults)."""
        super().__init__(robot, params)
        self._solver_name = solver or DEFAULT_SOLVER
        self._solver_settings = dict(solver_settings or {})
        self._limits: JointLimits | None = None
        self._limits_dt = 0.0
        self._damper_params = damper_params_of(params)
        self._posture_weight = float(np.sqrt(params.qp.posture))
        # Fail early on an unknown name, listing the installed solvers.
        self._solvers: list[QPSolver] = [make_solver(self._solver_name, **self._solver_settings)]
        # Every backend is fed from the compiled path. OSQP was kept on the numpy build until
        # its answers were refined (controller/solvers/osqp_backend.py: a solve whose
        # polishing fails is solved again tighter): before, some ticks were up to ~6e-3
        # rad/s off the optimum, on either build, and which ticks depended on the data's
        # last digits.
        compiled = compiled and self._solver_name in _COMPILED_BACKENDS
        self._ws = QpWorkspace(robot, params, self._damper_params) if compiled else None
        # DAQP is called directly on the buffers (no wrapper, no per-tick validation).
        self._direct = compiled and self._solver_name == DAQPSolver.name
        self._daqp_settings = self._solvers[0].settings if self._direct else {}
        # The fused path (one kernel call per step, DAQP between): daqp with the default
        # weights; the soft repulsion (qp.repulsion > 0) and the other backends go through
        # QpWorkspace.prepare.
        self._fast = self._direct and params.qp.repulsion == 0.0
        self._kn = qp_kernels.kernels()
        if self._fast and self._null_repulsion:  # hqp: level 1's interior optimum in closed form
            self._ws._prm[qp_kernels.S_L1_SHORTCUT] = 1.0
        if self._fast:  # a one-dimensional level 3 is solved in the kernel, as DAQP would
            self._ws._prm[qp_kernels.S_PRIMAL_TOL] = float(
                self._daqp_settings.get("primal_tol", daqp.Model().settings["primal_tol"])
            )

    @property
    def solver_name(self) -> str | None:
        return self._solver_name

    def reset(self) -> None:
        for s in self._solvers:
            s.reset()
        if self._ws is not None:
            self._ws._models.clear()

    def _solver(self, level: int) -> QPSolver:
        while len(self._solvers) <= level:
            self._solvers.append(make_solver(self._solver_name, **self._solver_settings))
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
            null_repulsion=self._null_repulsion,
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
        if self._ws is not None:
            return self._compute_compiled(state)
        pieces = self.pieces(state)
        problem = build_qp(pieces, self.params)
        try:
            sol = self._solver(0).solve(problem, time_left_s(state))
        except SolverError as exc:
            return self._failed(exc, 0.0)
        n = pieces.n
        return LawOutput(
            sol.x[:n].copy(),
            slack=float(max(sol.x[n], 0.0)),
            solve_time_s=sol.solve_time_s,
            info={"active_damper_rows": pieces.damper.n_active},
        )

    def _compute_compiled(self, state: TickState) -> LawOutput:
        ws = self._ws
        if not self._fast:
            return self._compute_prepared(state)
        code = ws.run(state, self.limits(state.dt_s), qp_kernels.FL_QP)
        start = time.perf_counter()
        try:
            if code:
                ws.raise_code(code, self._solver_name)
            x = ws.solve_warm(1, self._daqp_settings, time_left_s(state))
        except SolverError as exc:
            return self._failed(exc, time.perf_counter() - start)
        solve_time = time.perf_counter() - start
        n = ws.n
        s = x[n]
        return _law_output(x[:n], s if s > 0.0 else 0.0, solve_time, {"active_damper_rows": ws.p})

    def _compute_prepared(self, state: TickState) -> LawOutput:
        ws = self._ws
        start = time.perf_counter()
        try:
            ws.prepare(
                state, self.limits(state.dt_s), null_repulsion=False, fused_qp=self._solver_name
            )
            start = time.perf_counter()
            if self._direct:
                x = ws.solve_daqp(1, self._daqp_settings, time_limit_s=time_left_s(state))
                solve_time = time.perf_counter() - start
            else:
                sol = self._solver(0).solve(ws.problem(1), time_left_s(state))
                x, solve_time = sol.x, sol.solve_time_s
        except SolverError as exc:
            return self._failed(exc, time.perf_counter() - start)
        n = ws.n
        return LawOutput(
            x[:n].copy(),
            slack=float(max(x[n], 0.0)),
            solve_time_s=solve_time,
            info={"active_damper_rows": ws.p},
        )


class HqpLaw(_QpLawBase):
    """Law ``hqp``: lexicographic levels, each keeping the optimum of those above.

    1. safety: minimise the damper slack under the hard constraints, over ``[q̇; s]``;
    2. task: EE tracking (orientation lock hard in Reduced mode) over q̇, the slack fixed
       at level 1's optimum as data (damper rows ``≤ h + s* + tol``, relative ``tol``);
    3. posture and smoothness over z in ``q̇ = q̇_task + N z``, N an orthonormal basis of
       ``null([J_track; A_eq])``: level 2's tracked rows are kept exactly, without the
       ill-conditioned tolerance slabs of earlier versions (skipped when there is no
       redundancy, e.g. a 6-DOF arm).

    ``info["level_times_s"]`` holds the three levels' solve times, s (0 for a skipped level).
    """

    name = "hqp"
    _null_repulsion = True

    def compute(self, state: TickState) -> LawOutput:
        if self._ws is not None:
            return self._compute_compiled(state)
        pieces = self.pieces(state)
        n = pieces.n
        slack = 0.0
        times = [0.0, 0.0, 0.0]
        try:
            if pieces.damper.n_active > 0:
                sol1 = self._solver(0).solve(build_hqp_level1(pieces), time_left_s(state))
                times[0] = sol1.solve_time_s
                slack = float(max(sol1.x[n], 0.0))
            tol = hqp_slack_tolerance(slack, self._damper_params)
            level2 = build_hqp_level2(pieces, self.params, slack, tol)
            sol2 = self._solver(1).solve(level2, time_left_s(state))
            times[1] = sol2.solve_time_s
            dq = sol2.x.copy()
            basis = hqp_level3_basis(pieces, slack, dq, tol)
            if basis.shape[1] > 0:
                level3 = build_hqp_level3(pieces, slack, dq, basis, tol)
                sol3 = self._solver(2).solve(level3, time_left_s(state))
                times[2] = sol3.solve_time_s
                dq = dq + basis @ sol3.x
        except SolverError as exc:
            return self._failed(exc, sum(times))
        return LawOutput(
            dq,
            slack=slack,
            solve_time_s=sum(times),
            info={"active_damper_rows": pieces.damper.n_active, "level_times_s": tuple(times)},
        )

    def _solve_level(self, state: TickState, level: int, r: int = 0) -> tuple[np.ndarray, float]:
        """Solve the workspace's level ``level`` (1, 2, 3) within what is left of the tick's
        budget: (x, solve time in s)."""
        ws = self._ws
        start = time.perf_counter()
        if self._direct:
            x = ws.solve_daqp(level, self._daqp_settings, r, time_left_s(state))
            return x, time.perf_counter() - start
        sol = self._solver(level - 1).solve(ws.problem(level, r), time_left_s(state))
        return sol.x, sol.solve_time_s

    def _compute_compiled(self, state: TickState) -> LawOutput:
        if not self._fast:
            return self._compute_prepared(state)
        ws = self._ws
        kn = self._kn
        fw, iw = ws._fw, ws._iw
        code = ws.run(state, self.limits(state.dt_s), qp_kernels.FL_HQP)
        t1 = t2 = t3 = 0.0
        start = time.perf_counter()
        try:
            if code:
                ws.raise_code(code, self._solver_name)
            x1 = ws._none
            if ws.need_level1:
                x1 = ws.solve_warm(1, self._daqp_settings, time_left_s(state))
                t1 = time.perf_counter() - start
            elif ws.p > 0:  # level 1 solved in the kernel (s* = 0): its share of time
                x1 = ws._zero_x
                t1 = time.perf_counter() - start
            code = kn.level2_fused(fw, iw, ws._sense_all, x1)
            if code:
                ws.raise_code(code, self._solver_name)
            s2 = time.perf_counter()
            x2 = ws.solve_warm(2, self._daqp_settings, time_left_s(state))
            s3 = time.perf_counter()
            t2 = s3 - s2
            z = ws._none
            r = kn.level3_fused(fw, iw, x2)
            if r > 0:
                s3 = time.perf_counter()
                z = ws.solve_daqp(3, self._daqp_settings, r, time_left_s(state))
                t3 = time.perf_counter() - s3
            elif r < 0:  # solved in the kernel (one redundant direction): its share of time
                t3 = time.perf_counter() - s3
        except SolverError as exc:
            return self._failed(exc, time.perf_counter() - start)
        dq = np.empty(ws.n)
        kn.command(fw, iw, z, dq)
        slack = float(ws._prm[qp_kernels.S_SLACK])
        return _law_output(
            dq, slack, t1 + t2 + t3,
            {"active_damper_rows": ws.p, "level_times_s": (t1, t2, t3)},
        )  # fmt: skip

    def _compute_prepared(self, state: TickState) -> LawOutput:
        ws = self._ws
        ws.prepare(state, self.limits(state.dt_s), null_repulsion=True)
        n = ws.n
        name = self._solver_name
        slack = 0.0
        times = [0.0, 0.0, 0.0]
        start = time.perf_counter()
        try:
            if ws.p > 0:
                ws.assemble_level1(name, state.dq_prev)
                x1, times[0] = self._solve_level(state, 1)
                slack = float(max(x1[n], 0.0))
            tol = hqp_slack_tolerance(slack, self._damper_params)
            r0 = ws.null_basis()
            ws.assemble_level2(name, r0, slack + tol, state.dq_prev)
            x2, times[1] = self._solve_level(state, 2)
            dq = np.array(x2[:n], dtype=np.float64)
            if r0 > 0:
                r, _ = ws.level3(r0, slack + tol, dq)
                if r > 0:
                    z, times[2] = self._solve_level(state, 3, r)
                    dq = dq + ws.N[:, :r] @ z
        except SolverError as exc:
            return self._failed(exc, time.perf_counter() - start)
        return LawOutput(
            dq,
            slack=slack,
            solve_time_s=sum(times),
            info={"active_damper_rows": ws.p, "level_times_s": tuple(times)},
        )
