"""Repulsion of the closest control point (paper §3.3, docs/architecture.md §5).

Conventions (all distances are surface distances from ``tasks.geometry``: the gap between the
region's surface and the obstacle sphere's surface, metres):

- ``n`` is the unit normal from the obstacle centre to the robot point P_r.
- Approach speed of obstacle j towards region k: ``v_approach = n^T v_obs`` (m/s), positive
  when the obstacle moves towards the robot point (along +n shrinks the distance). Only the
  obstacle's own velocity counts: the robot's velocity is what the controller chooses, and
  feeding it back into the influence radius would couple the radius to the command.
- Influence radius: ``r_eff = clip(r_0 + T_react max(0, v_approach), r_0, r_max)``.
- Activation, C^1 in d: ``a_v = 1`` for ``d <= d_crit``, ``0`` for ``d >= r_eff``, and
  ``(1 + cos(pi (d - d_crit) / (r_eff - d_crit))) / 2`` between (zero slope at both ends).
- Repulsive velocity of the control point: ``x0_dot = a_v v_rep n`` (m/s, world).

The control point is the pair with the largest activation (ties at full activation, i.e.
several pairs within d_crit, go to the smallest distance). With one influence radius for all
pairs this is simply the closest pair (the paper's rule); with speed-dependent radii a fast
obstacle slightly further away can win over a slow one that is closer but barely inside its
smaller radius.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from robots.errors import InputError
from tasks.base import LeastSquares, Objective
from tasks.geometry import RegionDistances
from tasks.kernels import kernels
from tasks.obstacles import ObstacleSet

# Up to this many (region, obstacle) pairs closest_repulsion works on whole arrays.
_DENSE_PAIRS = 1024

__all__ = [
    "Repulsion",
    "RepulsionParams",
    "activation",
    "approach_speed",
    "closest_repulsion",
    "dense_fields",
    "influence_radius",
]


@dataclass(frozen=True)
class RepulsionParams:
    """Gains of the repulsion of the closest control point.

    Attributes:
        v_rep_m_s: repulsive speed at full activation, m/s (>= 0). Default 0.6.
        r0_m: influence radius of a still obstacle, m (> d_crit_m). Default 0.15.
        r_max_m: largest influence radius, m (>= r0_m). Default 0.30.
        t_react_s: reaction time: r_eff grows by ``t_react_s`` times the approach speed, s
            (>= 0). Default 0.3.
        d_crit_m: critical distance at and below which the activation is 1, m (>= 0).
            Default 0.06.
    """

    v_rep_m_s: float = 0.6
    r0_m: float = 0.15
    r_max_m: float = 0.30
    t_react_s: float = 0.3
    d_crit_m: float = 0.06

    def __post_init__(self) -> None:
        if not self.v_rep_m_s >= 0.0:
            raise InputError(f"RepulsionParams.v_rep_m_s: must be >= 0, got {self.v_rep_m_s}")
        if not self.d_crit_m >= 0.0:
            raise InputError(f"RepulsionParams.d_crit_m: must be >= 0, got {self.d_crit_m}")
        if not self.r0_m > self.d_crit_m:
            raise InputError(
                f"RepulsionParams.r0_m: must be > d_crit_m = {self.d_crit_m}, got {self.r0_m}"
            )
        if not self.r_max_m >= self.r0_m:
            raise InputError(
                f"RepulsionParams.r_max_m: must be >= r0_m = {self.r0_m}, got {self.r_max_m}"
            )
        if not self.t_react_s >= 0.0:
            raise InputError(f"RepulsionParams.t_react_s: must be >= 0, got {self.t_react_s}")


def approach_speed(distances: RegionDistances, obstacles: ObstacleSet) -> np.ndarray:
    """(K, M) approach speed ``n^T v_obs`` of each obstacle towards each region, m/s.

    Positive when obstacle j moves towards region k's closest point.
    """
    # n (K, M, 3) . v (M, 3) -> (K, M); vecdot has less overhead, einsum streams big arrays faster
    if distances.dist_m.size <= _DENSE_PAIRS:
        return np.vecdot(distances.normal, obstacles.velocity_m_s)
    return np.einsum("kmi,mi->km", distances.normal, obstacles.velocity_m_s)


def influence_radius(
    distances: RegionDistances, obstacles: ObstacleSet, params: RepulsionParams
) -> np.ndarray:
    """(K, M) influence radius ``clip(r_0 + T_react max(0, n^T v_obs), r_0, r_max)``, m.

    For a point cloud (more pairs than the dense limit) only the pairs that their radius
    could make active (closer than ``min(r_max, r_0 + T_react |v_j|)``) get their own
    radius; the others get ``r_0``, which leaves them inactive as their own would.
    """
    out = np.empty(distances.dist_m.shape)
    gains = (float(params.r0_m), float(params.t_react_s), float(params.r_max_m))
    vel = obstacles.velocity_m_s
    kn = kernels()
    if distances.dist_m.size <= _DENSE_PAIRS:
        kn.radius_dense(distances._normals3(), vel, *gains, out)
    elif distances.has_stored_normals():
        kn.radius_sparse_stored(distances.dist_m, distances._normals3(), vel, *gains, out)
    else:
        kn.radius_sparse(
            distances.dist_m,
            distances.t,
            distances._seg_a,
            distances._seg_ab,
            distances._obstacle_m,
            vel,
            *gains,
            out,
        )
    return out


def dense_fields(distances: RegionDistances) -> tuple[np.ndarray, np.ndarray] | None:
    """The stored (3, K, M) normals and closest points of every pair, component-major, or
    None when they are not both stored (a point cloud, or distances built from (K, M, 3)
    arrays). For compiled consumers (``controller.laws.dls_kernels``); treat as read-only.
    """
    n3 = distances._n3
    p3 = distances._p3
    if n3 is None or p3 is None:
        return None
    return n3, p3


def _speed_to_radius(speed: np.ndarray, params: RepulsionParams) -> np.ndarray:
    """In place: approach speed (m/s) -> ``clip(r_0 + T_react max(0, speed), r_0, r_max)``."""
    np.maximum(speed, 0.0, out=speed)
    speed *= params.t_react_s
    speed += params.r0_m
    np.minimum(speed, params.r_max_m, out=speed)
    return speed


def activation(dist_m: ArrayLike, d_crit_m: float, r_eff_m: ArrayLike) -> np.ndarray:
    """C^1 activation: 1 for d <= d_crit, 0 for d >= r_eff, a raised cosine between.

    Args:
        dist_m: distances, any shape, m.
        d_crit_m: critical distance, m.
        r_eff_m: influence radius, broadcastable to ``dist_m``, m (> d_crit_m).

    Returns:
        Array like ``dist_m`` with values in [0, 1].
    """
    d = np.asarray(dist_m, dtype=np.float64)
    r_eff = np.asarray(r_eff_m, dtype=np.float64)
    if not (r_eff > d_crit_m).all():
        raise InputError(f"activation: r_eff_m must be > d_crit_m = {d_crit_m}, got {r_eff}")
    s = np.asarray((d - d_crit_m) / (r_eff - d_crit_m))  # 0-d array for scalar input
    np.clip(s, 0.0, 1.0, out=s)
    s *= np.pi
    np.cos(s, out=s)
    s += 1.0
    s *= 0.5
    return s


@dataclass(frozen=True)
class Repulsion:
    """Repulsion of the control point of one tick.

    Attributes:
        region: index k of the region holding the control point.
        obstacle: index j of the obstacle.
        t: parameter in [0, 1] of the control point on region k's axis.
        p_robot_m: (3,) control point P_r, world, m.
        normal: (3,) unit vector from the obstacle centre to P_r.
        dist_m: surface distance, m.
        r_eff_m: influence radius of the pair, m.
        activation: a_v in [0, 1].
        jacobian: (3, n) linear Jacobian J_0p of P_r, world axes.
        velocity_m_s: (3,) repulsive velocity ``x0_dot = a_v v_rep n``, world, m/s.
    """

    region: int
    obstacle: int
    t: float
    p_robot_m: np.ndarray
    normal: np.ndarray
    dist_m: float
    r_eff_m: float
    activation: float
    jacobian: np.ndarray
    velocity_m_s: np.ndarray

    def least_squares(self, weight: float = 1.0) -> LeastSquares:
        """Residual ``w (J_0p dq - x0_dot)`` (docs/architecture.md §6, soft repulsion)."""
        return LeastSquares(self.jacobian * weight, self.velocity_m_s * weight)

    def objective(self, weight: float = 1.0) -> Objective:
        """``||w (J_0p dq - x0_dot)||^2`` as an Objective."""
        return self.least_squares(weight).objective()


def closest_repulsion(
    distances: RegionDistances,
    obstacles: ObstacleSet,
    jacobian_fn: Callable[[int, float], np.ndarray],
    params: RepulsionParams,
    *,
    r_eff_m: np.ndarray | None = None,
) -> Repulsion | None:
    """Repulsion of the most activated (normally the closest) control point.

    Args:
        distances: (K, M) region/obstacle distances of this tick.
        obstacles: the obstacles the distances were computed from (velocities are used).
        jacobian_fn: ``(k, t) -> (3, n)`` linear Jacobian of the point ``a_k + t (b_k - a_k)``,
            e.g. ``RobotModel.region_point_jacobian``. Called once, for the chosen pair.
        params: repulsion gains.
        r_eff_m: optional (K, M) influence radii already computed with ``influence_radius``
            for these distances and params (saves recomputing them); None = compute here,
            only for the pairs closer than ``r_max_m``.

    Returns:
        The Repulsion, or None when there is no obstacle or no pair is inside its influence
        radius (activation 0 everywhere).
    """
    dist = distances.dist_m
    m_count = dist.shape[1]
    if len(obstacles) != m_count:
        raise InputError(
            f"closest_repulsion: {len(obstacles)} obstacles but distances has {m_count} columns"
        )
    if dist.size == 0:
        return None
    k_min, j_min = distances.closest()
    if dist[k_min, j_min] >= params.r_max_m:
        return None  # r_eff <= r_max: nothing can be active
    # a_v is a decreasing function of s = (d - d_crit) / (r_eff - d_crit): the most activated
    # pair has the smallest s; every pair with s <= 0 has a_v = 1 and the closest of them is
    # the overall closest pair.
    # Whole arrays (a cloud's radii are cheap: influence_radius only works on the pairs of
    # moving obstacles that could become active).
    near = None
    if r_eff_m is None:
        near = distances.near_blocks(params.r0_m, params.t_react_s, params.r_max_m)
    if near is not None and not distances.has_stored_normals():
        # a point cloud with its block summary: radii and pick over the counted blocks only
        best, s_best, r_best = kernels().cloud_pick(
            dist, near, distances.t, distances._seg_a, distances._seg_ab,
            distances._obstacle_m, obstacles.velocity_m_s, float(params.r0_m),
            float(params.t_react_s), float(params.r_max_m), float(params.d_crit_m),
        )  # fmt: skip
    else:
        r_c = influence_radius(distances, obstacles, params) if r_eff_m is None else r_eff_m
        if r_c.shape != dist.shape:
            raise InputError(
                f"closest_repulsion: r_eff_m must have shape {dist.shape}, got {r_c.shape}"
            )
        best, s_best = kernels().pick(dist, r_c, float(params.d_crit_m))
        r_best = float(r_c.ravel()[best])
    if s_best >= 1.0:
        return None
    a_v = 1.0 if s_best <= 0.0 else 0.5 * (1.0 + math.cos(math.pi * s_best))
    k, j = divmod(best, m_count)
    t = float(distances.t[k, j])
    kj = (np.array([k], dtype=np.int64), np.array([j], dtype=np.int64))
    normal = distances.pair_normals(*kj)[0]
    return Repulsion(
        region=k,
        obstacle=j,
        t=t,
        p_robot_m=distances.pair_points(*kj)[0],
        normal=normal,
        dist_m=float(dist[k, j]),
        r_eff_m=r_best,
        activation=a_v,
        jacobian=jacobian_fn(k, t),
        velocity_m_s=normal * (a_v * params.v_rep_m_s),
    )
