"""The supervisor's safety filter: a control-barrier-function style QP on every proposal.

Every law's proposal ``q̇_law`` (n,) rad/s passes through one small QP: the joint velocity
closest to the proposal, measured first in the tool's task space, then in joint space,

    minimise   ‖W (J_tool (q̇ − q̇_law))‖² + μ ‖q̇ − q̇_law‖²

with ``J_tool`` the (6, n) tool Jacobian (world axes, rows [linear m/s; angular rad/s]) and
``W = diag(w_position ×3, w_orientation ×3)`` residual weights (the project's convention: a
weight multiplies the residual, as in ``QpWeights``). ``μ`` is small, so the filter gives up
the law's tool motion last and its self-motion first. Subject to

- velocity damper, one row per (region k, obstacle j) pair with ``d < r_eff``:
  ``−n̂ᵀ J_p(P_r) q̇ ≤ ξ (d − d_m)/(r_eff − d_m) − n̂ᵀ v_obs`` with ``d_m = d_s + margin``
  (``tasks.velocity_damper``'s rows, obstacle velocity included, so an approaching obstacle
  demands a retreat). ``r_eff`` (K, M) is the speed-grown influence radius of
  ``tasks.repulsion.influence_radius``;
- joint bounds (speed, position with braking, acceleration ``|q̇ − q̇_prev| ≤ q̈_max dt``):
  ``tasks.joint_limits.JointLimits.velocity_bounds``, exactly as the QP law uses them;
- in Reduced mode the orientation lock ``J_o q̇ = ω_d + k_o log3(R_d Rᵀ)``
  (``tasks.orientation_lock``, the QP law's rows) as an equality.

The rows of pairs still outside ``d_s + margin`` share one slack ``s ≥ 0``, penalised heavily
(linear and quadratic: an exact penalty, zero whenever the rows can hold), as in the QP
laws: an obstacle that closes faster than the damper allows while it is still away makes
the filter brake as hard as the bounds allow instead of failing. The rows of pairs inside
``d_s + margin`` are hard: there the filter is infeasible when it cannot make the pair
retreat, and only then does the supervisor stop.

No stall on rounding: the damper rows use ``d_s + margin`` as their safety distance, so a
command that holds them never takes the measured distance below ``d_s`` by rounding (the
supervisor's protective stop fires below ``d_s``). Between ``d_s`` and ``d_s + margin`` the
rows ask for a slow retreat, at most ``ξ margin/(r_eff − d_m)`` (4 mm/s with the defaults).

A proposal that already satisfies every constraint within ``tol`` passes unchanged (bit for
bit, no QP). Otherwise the QP is solved by DAQP (``daqp.solve``, dense dual active set) on
buffers allocated once per robot size and row capacity; the solution is clipped into the
joint box (it moves by at most DAQP's primal tolerance) and checked again. An infeasible QP
(an obstacle faster than the arm can flee within its acceleration limits, a damper row that
contradicts the bounds or the lock) or a non-finite input gives ``feasible=False``: the
supervisor then makes its decelerating protective stop. The filter never returns a
non-finite command.

The tick's arithmetic (finite checks, joint box, influence radii, the pairs' selection,
damper rows, slack, pass-through check, ``H, f`` and the acceptance of DAQP's answer) runs in
the compiled kernels of ``controller.filter_kernels``, one call per step, on the buffers;
given ``repulsion`` instead of ``r_eff_m``, the radii are computed there for the pairs that
need them (the supervisor's call: a point cloud costs one pass over its (K, M) distances).
The numpy implementation they replaced is the reference of ``tests/test_filter_kernels.py``.

:func:`build_filter_problem` builds the same QP as a :class:`qpsolvers.Problem` (tests,
replay, any other backend).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import daqp
import numpy as np
import qpsolvers

from controller import filter_kernels as fk
from controller.errors import ConfigError, VeerError
from robots.errors import InputError
from tasks.joint_limits import JointLimits
from tasks.orientation_lock import orientation_lock
from tasks.repulsion import _DENSE_PAIRS

if TYPE_CHECKING:
    from robots import RobotModel
    from tasks.geometry import RegionDistances
    from tasks.obstacles import ObstacleSet
    from tasks.reference_sample import ReferenceSample
    from tasks.repulsion import RepulsionParams

__all__ = [
    "REASON_INACCURATE",
    "REASON_INFEASIBLE",
    "REASON_NON_FINITE",
    "REASON_OK",
    "REASON_RETREAT",
    "REASON_SOLVER",
    "FilterInputError",
    "FilterParams",
    "FilterResult",
    "SafetyFilter",
    "build_filter_problem",
]

#: The proposal passed (unchanged, or corrected by the QP).
REASON_OK = "ok"
#: A NaN/inf in the proposal, the state, the distances, the radii or the obstacles.
REASON_NON_FINITE = "non_finite"
#: DAQP proved the filter's constraints have no common point.
REASON_INFEASIBLE = "infeasible"
#: No command keeps the close pairs retreating at the damper's rate; the command keeps
#: every close pair from getting any closer instead (feasible, reported).
REASON_RETREAT = "retreat"
#: DAQP stopped without a solution (iteration limit, cycling, ...).
REASON_SOLVER = "solver_failed"
#: DAQP's solution violates a constraint by more than the acceptance tolerance.
REASON_INACCURATE = "inaccurate"

_DAQP_INF = 1e30
_SENSE_INEQUALITY = 0
_SENSE_EQUALITY = 5
_DAQP_EXIT_OPTIMAL = 1
_DAQP_EXIT_INFEASIBLE = -1


class FilterInputError(VeerError, ValueError):
    """:func:`build_filter_problem` was given a non-finite input (there is no QP to build)."""


@dataclass(frozen=True)
class FilterParams:
    """Fixed parameters of the safety filter.

    Attributes:
        xi_m_s: Damper gain ξ: the closing speed allowed at ``d = r_eff``, m/s (> 0).
        d_safe_m: Safety distance d_s the supervisor's protective stop guards, m (>= 0).
        margin_m: The damper rows use ``d_s + margin_m`` as their safety distance, so
            rounding never takes a filtered command's distance below d_s, m (>= 0).
        k_o: Gain of the Reduced-mode orientation lock, 1/s (>= 0; the law's ``k_o``).
        w_position: Residual weight of the tool's linear rows, 1/(m/s) (>= 0).
        w_orientation: Residual weight of the tool's angular rows, 1/(rad/s) (>= 0).
        mu: Weight of ``‖q̇ − q̇_law‖²`` (> 0: keeps the QP strictly convex), 1/(rad/s)².
        tol: A proposal that violates no constraint by more than this passes unchanged;
            rad/s for the joint bounds and the lock, m/s for the damper rows (> 0).
        max_rows: Row capacity: at most this many damper rows (the closest pairs) per tick.
        accept_tol: A QP solution violating a damper row or the lock by more than this
            (after clipping into the joint box) is reported ``inaccurate`` (>= tol).
        primal_tol: DAQP's primal feasibility tolerance (> 0, <= tol).
        iter_limit: DAQP's iteration limit (an active-set solve of this size needs a few
            dozen at most; more means cycling).
        slack_weight: Penalty on the damper slack ``s`` (m/s), linear and quadratic (an exact
            penalty: zero slack whenever the rows can hold). The slack relaxes only the rows
            of pairs still outside ``d_s + margin``; the rows of pairs inside are hard.
        slack_max_m_s: Largest slack (a finite box keeps DAQP happy), m/s.
    """

    xi_m_s: float = 0.5
    d_safe_m: float = 0.03
    margin_m: float = 1e-3
    k_o: float = 5.0
    w_position: float = 1.0
    w_orientation: float = 0.5
    mu: float = 1e-3
    tol: float = 1e-9
    max_rows: int = 64
    accept_tol: float = 1e-7
    primal_tol: float = 1e-10
    iter_limit: int = 1000
    slack_weight: float = 1e4
    slack_max_m_s: float = 10.0

    def __post_init__(self) -> None:
        checks = (
            ("xi_m_s", self.xi_m_s > 0.0, "> 0"),
            ("d_safe_m", self.d_safe_m >= 0.0, ">= 0"),
            ("margin_m", self.margin_m >= 0.0, ">= 0"),
            ("k_o", self.k_o >= 0.0, ">= 0"),
            ("w_position", self.w_position >= 0.0, ">= 0"),
            ("w_orientation", self.w_orientation >= 0.0, ">= 0"),
            ("mu", self.mu > 0.0, "> 0"),
            ("tol", self.tol > 0.0, "> 0"),
            ("max_rows", self.max_rows >= 0, "an integer >= 0"),
            ("accept_tol", self.accept_tol >= self.tol, f">= tol = {self.tol}"),
            ("primal_tol", 0.0 < self.primal_tol <= self.tol, f"in (0, tol = {self.tol}]"),
            ("iter_limit", self.iter_limit >= 1, "an integer >= 1"),
            ("slack_weight", self.slack_weight > 0.0, "> 0"),
            ("slack_max_m_s", self.slack_max_m_s >= 0.0, ">= 0"),
        )
        for name, ok, valid in checks:
            value = getattr(self, name)
            if not (ok and math.isfinite(value)):
                raise ConfigError(f"filter.{name}", value, valid)

    @property
    def d_margin_m(self) -> float:
        """The damper rows' safety distance ``d_s + margin``, m."""
        return self.d_safe_m + self.margin_m


@dataclass(frozen=True)
class FilterResult:
    """What the filter lets through.

    Attributes:
        dq: (n,) joint velocity, rad/s, always finite. When ``feasible``, it satisfies every
            constraint of the filter (the proposal itself when it already did). When not, a
            fallback: the point of the joint box nearest to rest (zeros if even the box is
            unknown); the supervisor should make its decelerating stop instead.
        feasible: The filter found a command satisfying all its constraints.
        intervened: The command differs from the proposal (a QP was solved).
        correction_rad_s: ``max |dq − dq_law|``, rad/s (inf on a non-finite proposal).
        n_rows: Damper rows of the tick (pairs inside their influence radius, capped).
        reason: :data:`REASON_OK`, :data:`REASON_NON_FINITE`, :data:`REASON_INFEASIBLE`,
            :data:`REASON_SOLVER` or :data:`REASON_INACCURATE`.
        slack_m_s: Damper slack in use (0 when every row holds), m/s.
    """

    dq: np.ndarray
    feasible: bool
    intervened: bool
    correction_rad_s: float
    n_rows: int
    reason: str
    slack_m_s: float = 0.0


_new = object.__new__
_set = object.__setattr__


def _result(
    dq: np.ndarray,
    feasible: bool,
    intervened: bool,
    correction_rad_s: float,
    n_rows: int,
    reason: str,
    slack_m_s: float = 0.0,
) -> FilterResult:
    """A :class:`FilterResult` built without the frozen dataclass's seven
    ``object.__setattr__`` calls (the same object; a microsecond off every tick)."""
    r = _new(FilterResult)
    _set(
        r,
        "__dict__",
        {
            "dq": dq,
            "feasible": feasible,
            "intervened": intervened,
            "correction_rad_s": correction_rad_s,
            "n_rows": n_rows,
            "reason": reason,
            "slack_m_s": slack_m_s,
        },
    )
    return r


def _finite(x: np.ndarray) -> bool:
    """Every entry of the contiguous ``x`` finite: ``x · x`` is NaN/inf iff one is (or |x| is
    beyond 1e154, which no joint velocity, distance or radius is: failing safe)."""
    flat = x.ravel()
    return math.isfinite(np.dot(flat, flat))


def _vector(name: str, x: np.ndarray, n: int) -> np.ndarray:
    """``x`` as a C-contiguous float64 (n,) array (the kernels' type), or InputError."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    if x.shape != (n,):
        raise InputError(f"SafetyFilter.apply: {name} must have shape ({n},), got {x.shape}")
    return x


class SafetyFilter:
    """The filter for one robot: buffers allocated once, :meth:`apply` every tick.

    The tick's arithmetic runs in the compiled kernels of ``controller.filter_kernels``
    (one call builds the joint box, the damper rows and the pass-through check).

    Args:
        robot: Kinematic model; :meth:`apply` reads it as last updated (at ``q``).
        params: Filter parameters.
        limits: Joint limits (built for the control period; rebuilt, cached, if
            :meth:`apply` is called with another ``dt_s``).
    """

    def __init__(self, robot: RobotModel, params: FilterParams, limits: JointLimits) -> None:
        self.robot = robot
        self.params = params
        n = robot.nq
        if limits.n != n:
            raise ConfigError("filter.limits", limits.n, f"limits for {n} joints")
        self.n = n
        rows = params.max_rows + 3  # damper rows, then the orientation lock
        # Variables x = [q̇ (n); s]: simple bounds on all n + 1, then the rows.
        m = n + 1 + rows
        self._w = np.array([params.w_position] * 3 + [params.w_orientation] * 3)
        self._Jt = np.empty((6, n))  # the tool Jacobian, a writable copy for the kernel
        # One float64 workspace holds the kernel's fixed arrays (one argument instead of
        # eleven: numba's call costs per argument); the attributes are views of it.
        jac_in = robot.point_jacobian_inputs()
        frame_ids = jac_in.frame_ids
        e_count = frame_ids.shape[0]
        o_fp, o_sup, o_c, o_bu, o_bl, o_dt, o_ts, o_jt, o_h, o_f, size = fk._layout(
            n, e_count, rows
        )
        ws = self._ws = np.zeros(size)
        self._lim = ws[:o_fp].reshape(4, n)  # q_min, q_max, v_max, a_max
        self._fp = ws[o_fp:o_sup]
        self._support = ws[o_sup:o_c].reshape(e_count, n)
        self._support[...] = jac_in.support
        self._C = ws[o_c:o_bu].reshape(rows, n + 1)  # [damper rows; lock rows], slack column
        self._bupper = ws[o_bu : o_bu + m]
        self._blower = ws[o_bl : o_bl + m]
        self._blower[n + 1 :] = -_DAQP_INF
        self._tsup = ws[o_ts:o_jt]  # 1 where joint c moves the tool
        self._Jt_kernel = ws[o_jt:o_h].reshape(6, n)
        self._H = ws[o_h:o_f].reshape(n + 1, n + 1)
        self._H[n, n] = 2.0 * params.slack_weight
        self._f = ws[o_f : o_f + n + 1]
        self._f[n] = params.slack_weight
        self._sense = np.zeros(m, dtype=np.intc)
        # Each damper row's ξ(d − d_m)/(r_eff − d_m) term (negative inside the margin).
        self._dterm = ws[o_dt : o_dt + rows]
        self._settings = {
            "primal_tol": params.primal_tol,
            "iter_limit": params.iter_limit,
        }
        self._kn = fk.kernels()
        self._fill_kernel = self._kn.fill
        fp = self._fp
        fp[fk.F_XI] = params.xi_m_s
        fp[fk.F_D_MARGIN] = params.d_margin_m
        fp[fk.F_TOL] = params.tol
        fp[fk.F_SLACK_MAX] = params.slack_max_m_s
        fp[fk.F_MU] = params.mu
        fp[fk.F_W : fk.F_W + 6] = self._w
        self._repulsion: RepulsionParams | None = None  # whose gains are in fp
        self._set_limits(limits)
        # The robot's region point Jacobian data (robots.kernels._point_jacobians' inputs).
        self._J_world = jac_in.J_world
        tool_row = self._tool_row(robot, jac_in.J_world)
        head = [jac_in.ia.shape[0], e_count, rows, tool_row]
        self._ip = np.concatenate([head, frame_ids, jac_in.ia, jac_in.ib]).astype(np.int64)
        # Full mode: the kernel writes H, f when the proposal does not pass (no Python call,
        # no copy of the tool Jacobian), when it can read the tool's position.
        self._check_flags = fk.FLAG_CHECK | (fk.FLAG_OBJECTIVE if tool_row >= 0 else 0)
        # DAQP's arguments for p damper rows (full mode: no equality, sense all zero).
        self._solve_args: dict[int, tuple] = {}
        # Kernel scratch, grown to the largest scene seen (K M candidate pairs at most).
        self._iwork = np.zeros(params.max_rows + 64, dtype=np.int64)
        self._fwork = np.zeros(1 + 64 * 3)
        # The tick's kernel reads the fixed arrays by address (``filter_kernels.fill_fixed``:
        # six arguments fewer) when the frame positions are one live array it can read.
        self._pos_live = robot.point_jacobian_positions()
        if self._pos_live is not robot.point_jacobian_positions():
            self._pos_live = None
        self._fx: np.ndarray | None = None
        self._set_fixed()
        # Stand-ins for the arrays a tick without them does not read.
        self._no_km = np.zeros((1, 1))
        self._no_3km = np.zeros((3, 1, 1))
        self._no_k3 = np.zeros((1, 3))
        self._no_near = np.zeros((1, 0), dtype=np.int64)  # no cloud summary

    def _set_fixed(self) -> None:
        """``_fx``: the addresses of the kernel's fixed arrays (after any is reallocated), or
        None when the positions are not one live array (then ``fill`` takes them all)."""
        self._fx = None
        if self._pos_live is not None:
            self._fx = fk.fixed_addresses(
                self._ws, self._ip, self._J_world, self._pos_live, self._iwork, self._fwork
            )
        self._fill_fixed = self._kn.fill_fixed

    def _tool_row(self, robot: RobotModel, J_world: np.ndarray) -> int:
        """The tool's row in ``robot.point_jacobian_positions()`` for the kernel's tool
        Jacobian (the joints that move it into ``_tsup``), or -1 when the positions are not
        every frame's or the kernel's Jacobian is not the model's (then ``_objective``)."""
        model = robot.model
        pos = robot.point_jacobian_positions()
        tool_id = model.getFrameId(robot.tool_frame)
        if pos.shape != (model.nframes, 3) or pos.dtype != np.float64:
            return -1
        tsup = self._tsup
        tsup[:] = 0.0
        for joint in model.supports[model.frames[tool_id].parentJoint]:
            if joint > 0:
                tsup[model.idx_vs[joint]] = 1.0
        J = np.asarray(J_world)
        Jt = np.empty((6, self.n))
        Jt[:3] = (J[:3] + np.cross(J[3:].T, pos[tool_id]).T) * tsup
        Jt[3:] = J[3:] * tsup
        if not np.allclose(Jt, robot.tool_jacobian(), rtol=0.0, atol=1e-12):
            return -1
        return int(tool_id)

    # ------------------------------------------------------------------ per tick

    def _set_limits(self, limits: JointLimits) -> None:
        self.limits = limits
        self._dt_s = limits.dt_s
        self._lim[...] = (
            limits.q_min_rad,
            limits.q_max_rad,
            limits.dq_max_rad_s,
            limits.ddq_max_rad_s2,
        )
        self._fp[fk.F_K_POSITION] = limits.gamma / limits.dt_s
        self._fp[fk.F_BRAKING] = 1.0 if limits.braking else 0.0

    def _limits_for(self, dt_s: float) -> JointLimits:
        if self.limits.dt_s != dt_s:
            self._set_limits(dataclasses.replace(self.limits, dt_s=dt_s))
        return self.limits

    def _kernel_fill(
        self,
        dq_law: np.ndarray,
        q: np.ndarray,
        dq_prev: np.ndarray,
        dt_s: float,
        distances: RegionDistances | None,
        obstacles: ObstacleSet | None,
        r_eff_m: np.ndarray | float | None,
        repulsion: RepulsionParams | None,
        check: bool,
    ) -> int:
        """The joint box and the damper rows into the buffers (``filter_kernels.fill``).

        Returns:
            ``2 p + passed`` (p damper rows; passed only with ``check``), or
            ``CODE_NON_FINITE`` / ``CODE_NON_FINITE_BOX`` on a non-finite input.

        Raises:
            ConfigError: radii missing with obstacles, or not above ``d_s + margin``.
            InputError: an array of the wrong shape; a pair of no region of the robot.
        """
        if dt_s != self._dt_s and dt_s > 0.0 and dt_s < math.inf:
            self._limits_for(dt_s)
        flags = self._check_flags if check else 0
        no_km, no_k3 = self._no_km, self._no_k3
        dist = t = r_mat = no_km
        n3, seg_a, seg_ab, po, vel = self._no_3km, no_k3, no_k3, no_k3, no_k3
        near = self._no_near
        if distances is not None and obstacles is not None and len(obstacles):
            dist = distances.dist_m
            if r_eff_m is not None:
                if np.ndim(r_eff_m):
                    r_mat = np.asarray(r_eff_m, dtype=np.float64)
                    if r_mat.shape != dist.shape:
                        r_mat = np.broadcast_to(r_mat, dist.shape)
                    rmode = fk.RADIUS_GIVEN
                else:
                    self._fp[fk.F_R_SCALAR] = float(r_eff_m)
                    rmode = fk.RADIUS_SCALAR
            elif repulsion is not None:
                if repulsion is not self._repulsion:
                    fp = self._fp
                    fp[fk.F_R0] = repulsion.r0_m
                    fp[fk.F_T_REACT] = repulsion.t_react_s
                    fp[fk.F_R_MAX] = repulsion.r_max_m
                    self._repulsion = repulsion
                # tasks.repulsion.influence_radius' three cases
                if dist.size <= _DENSE_PAIRS:
                    rmode = fk.RADIUS_DENSE
                elif distances.has_stored_normals():
                    rmode = fk.RADIUS_SPARSE_STORED
                else:
                    rmode = fk.RADIUS_SPARSE
            else:
                code = self._call(
                    dq_law, q, dq_prev, dt_s, 0, dist, t, r_mat, n3, seg_a, seg_ab, po, vel
                )
                if code < 0:
                    return code
                raise ConfigError("filter.r_eff_m", None, "influence radii with obstacles")
            # Normals: the stored field when there is one (computing it first where
            # influence_radius would: every pair of a small scene), else from the geometry.
            if rmode == fk.RADIUS_DENSE or distances.has_stored_normals():
                n3 = distances._n3
                if n3 is None:
                    n3 = distances._normals3()
                flags |= fk.FLAG_STORED_NORMALS
            else:
                seg_a, seg_ab, po = distances._seg_a, distances._seg_ab, distances._obstacle_m
            km = dist.size
            if self._fwork.shape[0] < 1 + dist.shape[1] + 2 * km:
                self._fwork = np.zeros(1 + dist.shape[1] + 2 * km)
                self._set_fixed()
            if self._iwork.shape[0] < km + self.params.max_rows:
                self._iwork = np.zeros(km + self.params.max_rows, dtype=np.int64)
                self._set_fixed()
            flags |= fk.FLAG_ROWS | (rmode << fk._RADIUS_SHIFT)
            t = distances.t
            vel = obstacles.velocity_m_s
            if rmode == fk.RADIUS_SPARSE or rmode == fk.RADIUS_SPARSE_STORED:
                fp = self._fp
                summary = distances.near_blocks(fp[fk.F_R0], fp[fk.F_T_REACT], fp[fk.F_R_MAX])
                if summary is not None:
                    near = summary
        fx = self._fx
        try:
            if fx is not None:
                code = self._fill_fixed(
                    dq_law, q, dq_prev, dt_s, fx, dist, t, r_mat, flags, n3, seg_a, seg_ab, po,
                    vel, near,
                )  # fmt: skip
            else:
                code = self._fill_kernel(
                    dq_law, q, dq_prev, dt_s, self._ws, self._ip, self._J_world,
                    self.robot.point_jacobian_positions(), dist, t, r_mat, flags, n3, seg_a,
                    seg_ab, po, vel, self._iwork, self._fwork, near,
                )  # fmt: skip
        except TypeError:  # no compiled signature: another dtype or rank
            code = self._call(
                dq_law, q, dq_prev, dt_s, flags, dist, t, r_mat, n3, seg_a, seg_ab, po, vel,
                near,
            )  # fmt: skip
        if code >= fk.CODE_NON_FINITE_BOX:
            return code
        return self._raise(code, dq_law, q, dq_prev, distances, obstacles, r_eff_m)

    def _raise(self, code, dq_law, q, dq_prev, distances, obstacles, r_eff_m) -> int:
        """The error of a negative kernel code other than non-finite."""
        m_count = 1 if distances is None else max(distances.dist_m.shape[1], 1)
        if code == fk.CODE_BAD_RADIUS:
            d_m = self.params.d_margin_m
            worst = float(self._fwork[0]) + d_m
            raise ConfigError("filter.r_eff_m", worst, f"> d_s + margin = {d_m} m")
        if code == fk.CODE_BAD_REGION:
            p = int(self._fwork[0])
            kk = self._iwork[:p] // m_count
            raise InputError(f"k must be in [0, {self._ip[0]}), got values {kk.min()}..{kk.max()}")
        if code == fk.CODE_BAD_T:
            raise InputError("t must be finite and in [0, 1]")
        shapes = {
            "dq_law": np.shape(dq_law),
            "q": np.shape(q),
            "dq_prev": np.shape(dq_prev),
            "distances": None if distances is None else distances.dist_m.shape,
            "t": None if distances is None else distances.t.shape,
            "r_eff_m": np.shape(r_eff_m),
            "velocity_m_s": None if obstacles is None else obstacles.velocity_m_s.shape,
        }
        raise InputError(
            f"SafetyFilter.apply: shapes do not fit {self.n} joints and the distances: {shapes}"
        )

    def _call(
        self, dq_law, q, dq_prev, dt_s, flags, dist, t, r_mat, n3, seg_a, seg_ab, po, vel,
        near=None,
    ):  # fmt: skip
        """``filter_kernels.fill`` on the buffers (inputs converted once when their dtype or
        rank is not the kernel's)."""
        robot = self.robot
        if near is None:
            near = self._no_near
        try:
            return self._fill_kernel(
                dq_law, q, dq_prev, dt_s, self._ws, self._ip, self._J_world,
                robot.point_jacobian_positions(), dist, t, r_mat, flags, n3, seg_a, seg_ab, po, vel,
                self._iwork, self._fwork, near,
            )  # fmt: skip
        except TypeError:  # no compiled signature: another dtype or rank
            n = self.n
            return self._fill_kernel(
                _vector("dq_law", dq_law, n), _vector("q", q, n), _vector("dq_prev", dq_prev, n),
                float(dt_s), self._ws, self._ip, self._J_world, robot.point_jacobian_positions(),
                np.asarray(dist, dtype=np.float64), np.asarray(t, dtype=np.float64), r_mat,
                flags, n3, seg_a, seg_ab, po, np.asarray(vel, dtype=np.float64), self._iwork,
                self._fwork, near,
            )  # fmt: skip

    def _lock(self, p: int, reference: ReferenceSample | None) -> int:
        """The Reduced mode's lock rows after the p damper rows; -1 when non-finite."""
        if reference is None:
            raise ConfigError("filter.reference", None, "a reference sample in Reduced mode")
        n, C, o = self.n, self._C, self.n + 1
        J = self.robot.tool_jacobian()
        T = self.robot.T_world_tool()
        lock = orientation_lock(J[3:], T[:3, :3], reference.R, reference.w_rad_s, self.params.k_o)
        if not _finite(lock.b):
            return -1
        C[p : p + 3, :n] = lock.A
        C[p : p + 3, n] = 0.0
        self._bupper[o + p : o + p + 3] = lock.b
        return 3

    def _fill(
        self,
        dq_law: np.ndarray,
        q: np.ndarray,
        dq_prev: np.ndarray,
        dt_s: float,
        distances: RegionDistances | None,
        obstacles: ObstacleSet | None,
        r_eff_m: np.ndarray | float | None,
        mode: str,
        reference: ReferenceSample | None,
        repulsion: RepulsionParams | None = None,
    ) -> tuple[np.ndarray, np.ndarray, int, int] | None:
        """Write the tick's constraint rows into the buffers; None on a non-finite input.

        Returns:
            (lower, upper, p, e): joint bounds (n,) rad/s, damper rows p (``C[:p]``,
            ``bupper[n+1:n+1+p]``) and lock rows e (``C[p:p+e]``, ``bupper[n+1+p:n+1+p+e]``);
            ``C``'s last column is the slack's (−1 on the soft damper rows).
        """
        if mode != "full" and mode != "reduced":
            raise ConfigError("filter.mode", mode, "'full' or 'reduced'")
        code = self._kernel_fill(
            dq_law, q, dq_prev, dt_s, distances, obstacles, r_eff_m, repulsion, False
        )
        if code < 0:
            return None
        p = code >> 1
        e = 0
        if mode == "reduced":
            e = self._lock(p, reference)
            if e < 0:
                return None
        n = self.n
        return self._blower[:n].copy(), self._bupper[:n].copy(), p, e

    def _objective(self, dq_law: np.ndarray) -> None:
        """``H = 2 (J_toolᵀ W² J_tool + μ I)``, ``f = −H q̇_law`` into the buffers."""
        np.copyto(self._Jt, self.robot.tool_jacobian())
        self._kn.objective(self._Jt, self._w, self.params.mu, dq_law, self._H, self._f)

    def _fallback(self, q: np.ndarray, dq_prev: np.ndarray, dt_s: float) -> np.ndarray:
        """The joint box's point nearest to rest; zeros when the box cannot be computed."""
        if not (math.isfinite(dt_s) and dt_s > 0.0 and _finite(q) and _finite(dq_prev)):
            return np.zeros(self.n)
        bounds = self._limits_for(dt_s).velocity_bounds(q, dq_prev)
        return np.clip(0.0, bounds.lower, bounds.upper)

    def _solve(
        self, rows: int, m: int, blower: np.ndarray, sense: np.ndarray
    ) -> tuple[np.ndarray, int]:
        """DAQP on the buffers: ``rows`` constraint rows, ``m`` bounds in all."""
        x, _, exitflag, _ = daqp.solve(
            self._H, self._f, self._C[:rows], self._bupper[:m], blower, sense, **self._settings
        )
        return x, exitflag

    def apply(
        self,
        dq_law: np.ndarray,
        *,
        q: np.ndarray,
        dq_prev: np.ndarray,
        dt_s: float,
        distances: RegionDistances | None,
        obstacles: ObstacleSet | None,
        r_eff_m: np.ndarray | float | None,
        mode: str = "full",
        reference: ReferenceSample | None = None,
        repulsion: RepulsionParams | None = None,
    ) -> FilterResult:
        """Filter one proposal.

        Args:
            dq_law: (n,) the law's joint velocity, rad/s (may be non-finite: then
                ``feasible=False``).
            q: (n,) joint positions, rad; the robot must already be updated at ``q``.
            dq_prev: (n,) previous command, rad/s.
            dt_s: Control period, s.
            distances: (K, M) region/obstacle distances at ``q`` (``tasks.geometry``), or
                None without obstacles.
            obstacles: The M obstacles the distances came from (their velocities are used).
            r_eff_m: (K, M) influence radii (``tasks.repulsion.influence_radius``) or a
                scalar, m (> ``d_safe_m + margin_m``); None without obstacles, or to have
                them computed from ``repulsion``.
            mode: ``"full"`` or ``"reduced"`` (orientation lock as an equality).
            reference: Desired tool motion (``R``, ``w_rad_s`` used), Reduced mode only.
            repulsion: With ``r_eff_m=None``: the radii are ``influence_radius(distances,
                obstacles, repulsion)``, computed in the kernel for the pairs they decide
                (the same numbers, without the (K, M) array).
        """
        return self._apply(
            dq_law, q, dq_prev, dt_s, distances, obstacles, r_eff_m, mode, reference, repulsion
        )

    def _apply(
        self,
        dq_law: np.ndarray,
        q: np.ndarray,
        dq_prev: np.ndarray,
        dt_s: float,
        distances: RegionDistances | None,
        obstacles: ObstacleSet | None,
        r_eff_m: np.ndarray | float | None,
        mode: str,
        reference: ReferenceSample | None,
        repulsion: RepulsionParams | None,
    ) -> FilterResult:
        """:meth:`apply` with positional arguments (the supervisor's call)."""
        if mode == "full":
            full = True
        elif mode == "reduced":
            full = False
        else:
            raise ConfigError("filter.mode", mode, "'full' or 'reduced'")
        code = self._kernel_fill(
            dq_law, q, dq_prev, dt_s, distances, obstacles, r_eff_m, repulsion, full
        )
        if code < 0:
            return _result(
                self._fallback(q, dq_prev, dt_s), False, True, math.inf, 0, REASON_NON_FINITE
            )
        p = code >> 1
        C, bupper = self._C, self._bupper
        kn = self._kn
        n = self.n
        o = n + 1
        if full:
            if code & 1:  # holds every constraint: passes bit for bit
                return _result(dq_law.copy(), True, False, 0.0, p, REASON_OK)
            if not self._check_flags & fk.FLAG_OBJECTIVE:
                self._objective(dq_law)
            e = 0
            m = o + p
            args = self._solve_args.get(p)
            if args is None:
                args = self._solve_args[p] = (
                    self._H,
                    self._f,
                    C[:p],
                    bupper[:m],
                    self._blower[:m],
                    self._sense[:m],
                )
            blower = args[4]
            x, _, exitflag, _ = daqp.solve(*args, **self._settings)
        else:
            e = self._lock(p, reference)
            if e < 0:
                return _result(
                    self._fallback(q, dq_prev, dt_s), False, True, math.inf, 0, REASON_NON_FINITE
                )
            if kn.passes(dq_law, C, bupper, self._blower, p, e, self.params.tol):
                return _result(dq_law.copy(), True, False, 0.0, p, REASON_OK)
            self._objective(dq_law)
            m = o + p + e
            sense = self._sense[:m]
            sense[o + p :] = _SENSE_EQUALITY
            blower = self._blower[:m]
            blower[o + p :] = bupper[o + p : m]  # equality: lower = upper = b
            x, exitflag = self._solve(p + e, m, blower, sense)
        reason = REASON_OK
        if exitflag == _DAQP_EXIT_INFEASIBLE and p:
            # No command keeps every close pair retreating at the damper's rate (an obstacle
            # faster than ξ, or parked inside the margin with the arm at rest): ask only that
            # no close pair gets closer, ḋ ≥ 0, and let the soft rows and the law's proposal
            # pull the rest. Stopping instead would leave the arm frozen next to the obstacle.
            hard = C[:p, n] == 0.0
            rows = bupper[o : o + p]
            relax = np.where(hard, np.minimum(self._dterm[:p], 0.0), 0.0)
            rows -= relax
            x, exitflag = self._solve(p + e, m, blower, self._sense[:m])
            reason = REASON_RETREAT
        if e:
            self._sense[o + p : m] = _SENSE_INEQUALITY
            blower[o + p :] = -_DAQP_INF
        if exitflag != _DAQP_EXIT_OPTIMAL:
            reason = REASON_INFEASIBLE if exitflag == _DAQP_EXIT_INFEASIBLE else REASON_SOLVER
            return _result(self._fallback(q, dq_prev, dt_s), False, True, math.inf, p, reason)
        # Clip x[:n] into the joint box (it moves by at most DAQP's primal tolerance), then
        # check the rows with the solution's slack. (An x the kernel has no signature for, not
        # a writable float64 vector, is copied into one first.)
        try:
            correction = kn.accept(x, dq_law, C, bupper, self._blower, p, e, self.params.accept_tol)
        except TypeError:
            x = np.array(x, dtype=np.float64)
            correction = kn.accept(x, dq_law, C, bupper, self._blower, p, e, self.params.accept_tol)
        if correction < 0.0:
            reason = REASON_SOLVER if correction == -1.0 else REASON_INACCURATE
            return _result(self._fallback(q, dq_prev, dt_s), False, True, math.inf, p, reason)
        slack = max(float(x[n]), 0.0)
        return _result(x[:n].copy(), True, True, correction, p, reason, slack)


def build_filter_problem(
    robot: RobotModel,
    params: FilterParams,
    limits: JointLimits,
    dq_law: np.ndarray,
    *,
    q: np.ndarray,
    dq_prev: np.ndarray,
    dt_s: float,
    distances: RegionDistances | None,
    obstacles: ObstacleSet | None,
    r_eff_m: np.ndarray | float | None,
    mode: str = "full",
    reference: ReferenceSample | None = None,
) -> qpsolvers.Problem:
    """The filter's QP of one tick as a :class:`qpsolvers.Problem` (same arguments as
    :class:`SafetyFilter` and :meth:`SafetyFilter.apply`; the robot updated at ``q``).

    Over ``x = [q̇; s]``: ``P = 2 diag(J_toolᵀ W² J_tool + μ I, w_s)``, ``q = [−P q̇_law; w_s]``;
    ``G x ≤ h`` the damper rows (``−s`` on the rows of pairs outside ``d_s + margin``);
    ``A x = b`` the orientation lock (Reduced mode, else None); ``lb, ub`` the joint bounds
    and ``0 ≤ s ≤ slack_max_m_s``.

    Raises:
        FilterInputError: on a non-finite input.
    """
    filt = SafetyFilter(robot, params, limits)
    filled = filt._fill(dq_law, q, dq_prev, dt_s, distances, obstacles, r_eff_m, mode, reference)
    if filled is None:
        raise FilterInputError("build_filter_problem: non-finite input, there is no QP to build")
    _, _, p, e = filled
    filt._objective(dq_law)
    n = filt.n
    o = n + 1
    A = b = None
    if e:
        A = filt._C[p : p + e].copy()
        b = filt._bupper[o + p : o + p + e].copy()
    return qpsolvers.Problem(
        filt._H.copy(),
        filt._f.copy(),
        filt._C[:p].copy(),
        filt._bupper[o : o + p].copy(),
        A,
        b,
        filt._blower[:o].copy(),
        filt._bupper[:o].copy(),
    )
