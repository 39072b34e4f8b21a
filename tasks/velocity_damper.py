"""Obstacle velocity damper (Faverjon-Tournassoud), one inequality row per close pair.

For a (region k, obstacle j) pair with surface distance d, unit normal n from the obstacle
centre to the robot point P_r and obstacle velocity v_obs, the distance changes at

    d_dot = n^T (J_p(P_r) dq - v_obs)

(the closest-point parameter t is held: at the minimum its variation does not change d to
first order). d shrinks when the robot point moves along -n or the obstacle along +n. The
damper lets d shrink no faster than

    d_dot >= -xi (d - d_s) / (r_eff - d_s)

so d approaches the safety distance d_s asymptotically and is pushed back above it when it is
below (the right side turns positive). With ``DamperParams.margin_m`` the damper holds
``d_s + margin`` instead (d_s replaced by it below). As ``G dq <= h``:

    G = -n^T J_p(P_r)                        (1, n)
    h =  xi (d - d_s) / (r_eff - d_s) - n^T v_obs

Rows are made for pairs with ``d < r_eff``. With ``max_rows`` only the closest ``max_rows``
pairs are kept; with ``pad`` the constraint always has exactly ``max_rows`` rows, the unused
ones inactive (``0 dq <= 1``), so that a warm-started solver sees a fixed structure. Real rows
come first, in ascending flat pair index ``k M + j`` (stable from tick to tick while the same
pairs stay close).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from robots.errors import InputError
from tasks.base import Constraint
from tasks.geometry import RegionDistances
from tasks.kernels import kernels
from tasks.obstacles import ObstacleSet

__all__ = ["DamperParams", "DamperRows", "velocity_damper"]

JacobiansFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class DamperParams:
    """Parameters of the velocity damper.

    Attributes:
        xi_m_s: damper gain: the allowed approach speed at ``d = r_eff``, m/s (> 0). Default 0.5.
        d_safe_m: safety distance the robot must never cross, m (>= 0). Default 0.03.
        r_eff_m: influence distance, scalar or (K, M) per pair (e.g. from
            ``tasks.repulsion.influence_radius``), m (> d_safe_m). Default 0.15.
        max_rows: keep at most this many rows (the closest pairs); None = no cap.
        pad: pad the constraint to exactly ``max_rows`` rows with inactive ``0 dq <= 1`` rows
            (requires ``max_rows``). Default False.
        margin_m: the damper holds ``d`` at ``d_safe_m + margin_m`` instead of ``d_safe_m``
            (``d_s`` is replaced by ``d_s + margin_m`` in both places of the damper law), m
            (>= 0). A solver that meets the row only to round-off then never ends a tick below
            ``d_safe_m`` itself, where the supervisor would stop the arm. Default 0.
    """

    xi_m_s: float = 0.5
    d_safe_m: float = 0.03
    r_eff_m: float | np.ndarray = 0.15
    max_rows: int | None = None
    pad: bool = False
    margin_m: float = 0.0

    def __post_init__(self) -> None:
        if not self.xi_m_s > 0.0:
            raise InputError(f"DamperParams.xi_m_s: must be > 0, got {self.xi_m_s}")
        if not self.d_safe_m >= 0.0:
            raise InputError(f"DamperParams.d_safe_m: must be >= 0, got {self.d_safe_m}")
        if not self.margin_m >= 0.0:
            raise InputError(f"DamperParams.margin_m: must be >= 0, got {self.margin_m}")
        if not (np.asarray(self.r_eff_m) > self.d_target_m).all():
            raise InputError(
                f"DamperParams.r_eff_m: must be > d_safe_m + margin_m = {self.d_target_m} "
                "everywhere"
            )
        if self.max_rows is not None and self.max_rows < 0:
            raise InputError(f"DamperParams.max_rows: must be None or >= 0, got {self.max_rows}")
        if self.pad and self.max_rows is None:
            raise InputError("DamperParams.pad: padding needs max_rows (got None)")

    @property
    def d_target_m(self) -> float:
        """Distance the damper holds, ``d_safe_m + margin_m``, m."""
        return self.d_safe_m + self.margin_m


@dataclass(frozen=True)
class DamperRows:
    """Velocity damper rows of one tick.

    Attributes:
        constraint: ``G dq <= h``; the first P rows are real, any further rows are padding.
        pairs: (P, 2) int (region k, obstacle j) of the real rows.
        dist_m: (P,) surface distances of the real rows, m.
        r_eff_m: (P,) influence distances used for the real rows, m.
    """

    constraint: Constraint
    pairs: np.ndarray
    dist_m: np.ndarray
    r_eff_m: np.ndarray

    @property
    def n_active(self) -> int:
        """P, the number of real (non-padding) rows."""
        return self.pairs.shape[0]


def velocity_damper(
    distances: RegionDistances,
    obstacles: ObstacleSet,
    jacobians_fn: JacobiansFn,
    params: DamperParams,
    *,
    nq: int | None = None,
    r_eff_m: np.ndarray | None = None,
) -> DamperRows:
    """Velocity damper rows for every pair inside its influence distance.

    Args:
        distances: (K, M) region/obstacle distances of this tick.
        obstacles: the obstacles the distances came from (velocities are used).
        jacobians_fn: ``(k (P,) int, t (P,) float) -> (P, 3, n)`` linear Jacobians of the
            region axis points, world axes, e.g. ``RobotModel.region_point_jacobians``.
            Called once per tick, only when at least one row is real.
        params: damper parameters.
        nq: number of joints n; needed only to shape an empty constraint. When None and no
            pair is close, ``jacobians_fn`` is called with empty arrays to learn n.
        r_eff_m: (K, M) influence distances of this tick, overriding ``params.r_eff_m``
            (so one ``DamperParams`` serves every tick); must be > ``params.d_target_m``.

    Returns:
        DamperRows; the constraint has P rows (or ``max_rows`` with ``pad``).
    """
    dist = distances.dist_m
    m_count = dist.shape[1]
    if len(obstacles) != m_count:
        raise InputError(
            f"velocity_damper: {len(obstacles)} obstacles but distances has {m_count} columns"
        )
    r_eff_all = params.r_eff_m if r_eff_m is None else r_eff_m
    per_pair = isinstance(r_eff_all, np.ndarray) and r_eff_all.ndim > 0
    if per_pair and r_eff_all.shape != dist.shape:
        raise InputError(
            f"velocity_damper: r_eff_m must be a scalar or shape {dist.shape}, "
            f"got {r_eff_all.shape}"
        )

    # Selection and rows are compiled loops (tasks.kernels); real rows in ascending flat
    # pair index k M + j, the closest ``max_rows`` when capped.
    kn = kernels()
    cap = params.max_rows
    room = dist.size if cap is None else cap
    flat = np.empty(room, dtype=np.int64)
    kk = np.empty(room, dtype=np.int64)
    jj = np.empty(room, dtype=np.int64)
    d_rows = np.empty(room)
    r_rows = np.empty(room)
    t_rows = np.empty(room)
    if per_pair and r_eff_all.dtype != np.float64:
        r_eff_all = r_eff_all.astype(np.float64)
    r_mat = r_eff_all if per_pair else dist
    r_scalar = 0.0 if per_pair else float(r_eff_all)
    p = kn.damper_select(
        dist, distances.t, r_mat, r_scalar, per_pair, -1 if cap is None else cap,
        flat, kk, jj, d_rows, r_rows, t_rows,
    )  # fmt: skip
    if p < room:
        kk, jj, d_rows, r_rows, t_rows = kk[:p], jj[:p], d_rows[:p], r_rows[:p], t_rows[:p]
    pairs = np.stack((kk, jj), axis=1)

    n_rows = cap if params.pad else p
    if p:
        jac = jacobians_fn(kk, t_rows)  # (P, 3, n)
        normal = distances.pair_normals(kk, jj)  # (P, 3)
        G = np.empty((n_rows, jac.shape[2]))
        h = np.empty(n_rows)
        kn.damper_rows(
            jac, normal, d_rows, r_rows, jj, obstacles.velocity_m_s,
            float(params.xi_m_s), float(params.d_target_m), G, h,
        )  # fmt: skip
    else:
        if nq is None:
            nq = jacobians_fn(np.zeros(0, dtype=np.intp), np.zeros(0)).shape[2]
        G = np.zeros((n_rows, nq))
        h = np.ones(n_rows)
    return DamperRows(constraint=Constraint(G, h), pairs=pairs, dist_m=d_rows, r_eff_m=r_rows)
