"""Distances between the robot's safety regions (capsules, spheres) and sphere obstacles.

A region k is a capsule: the set of points within ``r_k`` of its axis segment ``a_k -> b_k``;
a sphere region has ``a_k == b_k``. An obstacle j is a sphere of radius ``rho_j`` (a point has
``rho_j = 0``). For every pair (k, j) the closest point on the axis segment to the obstacle
centre ``P_o`` is ``P_r = a + t (b - a)``, ``t`` in [0, 1], and

    dist = |P_r - P_o| - r_k - rho_j          (surface distance, negative = penetration)
    n    = (P_r - P_o) / |P_r - P_o|          (unit, from the obstacle centre to the robot)

Everything is vectorised over regions x obstacles (no Python loop over pairs).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from robots.errors import InputError
from tasks.obstacles import ObstacleSet

__all__ = ["RegionDistances", "region_distances", "segment_point_closest"]

# Below these the segment is treated as a point and the pair as coincident (no division).
_MIN_SEGMENT_SQ_M2 = 1e-20
_MIN_CENTRE_DIST_M = 1e-12


#: Above this many (region, obstacle) pairs (a point cloud) only distances and axis
#: parameters are computed for every pair; closest points and normals are computed for
#: the pairs asked for (``pair_points``/``pair_normals``) or, on first access, for all.
CLOUD_PAIRS = 2048


class RegionDistances:
    """Distances of every (region k, obstacle j) pair, world frame.

    Attributes:
        dist_m: (K, M) surface distance ``|P_r - P_o| - r_k - rho_j``, metres (negative =
            penetration).
        t: (K, M) parameter in [0, 1] of ``P_r`` on the region's axis segment a -> b.
        p_robot_m: (K, M, 3) closest point ``P_r`` on the region's axis segment, metres.
        normal: (K, M, 3) unit vector from the obstacle centre to ``P_r``. When the two
            coincide it is a unit vector perpendicular to the region's axis (+z for a sphere
            region).

    For a point cloud (more than :data:`CLOUD_PAIRS` pairs) ``p_robot_m`` and ``normal``
    are computed on first access; :meth:`pair_points` and :meth:`pair_normals` give them
    for a few pairs without that cost. Treat every array as read-only.
    """

    __slots__ = ("_normal", "_obstacle_m", "_p_robot", "_seg_a", "_seg_ab", "dist_m", "t")

    def __init__(
        self,
        dist_m: np.ndarray,
        t: np.ndarray,
        p_robot_m: np.ndarray | None = None,
        normal: np.ndarray | None = None,
        *,
        seg_a_m: np.ndarray | None = None,
        seg_ab_m: np.ndarray | None = None,
        obstacle_m: np.ndarray | None = None,
    ) -> None:
        shape = dist_m.shape
        if len(shape) != 2:
            raise InputError(f"RegionDistances.dist_m: expected shape (K, M), got {shape}")
        if t.shape != shape:
            raise InputError(f"RegionDistances.t: expected shape {shape}, got {t.shape}")
        shape3 = (*shape, 3)
        if p_robot_m is not None and p_robot_m.shape != shape3:
            raise InputError(
                f"RegionDistances.p_robot_m: expected shape {shape3}, got {p_robot_m.shape}"
            )
        if normal is not None and normal.shape != shape3:
            raise InputError(f"RegionDistances.normal: expected shape {shape3}, got {normal.shape}")
        if (p_robot_m is None or normal is None) and (
            seg_a_m is None or seg_ab_m is None or obstacle_m is None
        ):
            raise InputError(
                "RegionDistances: without p_robot_m and normal, seg_a_m, seg_ab_m and "
                "obstacle_m are needed to compute them"
            )
        self.dist_m = dist_m
        self.t = t
        self._p_robot = p_robot_m
        self._normal = normal
        self._seg_a = seg_a_m
        self._seg_ab = seg_ab_m
        self._obstacle_m = obstacle_m

    @property
    def shape(self) -> tuple[int, int]:
        """(K, M): number of regions and of obstacles."""
        return self.dist_m.shape

    @property
    def p_robot_m(self) -> np.ndarray:
        """(K, M, 3) closest points on the region axes, metres."""
        if self._p_robot is None:
            k_count, m_count = self.dist_m.shape
            kk, jj = np.divmod(np.arange(k_count * m_count), m_count)
            self._p_robot = self.pair_points(kk, jj).reshape(k_count, m_count, 3)
        return self._p_robot

    @property
    def normal(self) -> np.ndarray:
        """(K, M, 3) unit normals from the obstacle centres to the robot points."""
        if self._normal is None:
            k_count, m_count = self.dist_m.shape
            kk, jj = np.divmod(np.arange(k_count * m_count), m_count)
            self._normal = self.pair_normals(kk, jj).reshape(k_count, m_count, 3)
        return self._normal

    def pair_points(self, kk: np.ndarray, jj: np.ndarray) -> np.ndarray:
        """(P, 3) closest points ``P_r`` of the pairs ``(kk[i], jj[i])``, metres."""
        if self._p_robot is not None:
            return _gather_pairs(self._p_robot, kk * self.dist_m.shape[1] + jj)
        t = self.t.ravel().take(kk * self.dist_m.shape[1] + jj)
        return self._seg_a.take(kk, axis=0) + self._seg_ab.take(kk, axis=0) * t[:, None]

    def pair_normals(self, kk: np.ndarray, jj: np.ndarray) -> np.ndarray:
        """(P, 3) unit normals of the pairs ``(kk[i], jj[i])``."""
        if self._normal is not None:
            return _gather_pairs(self._normal, kk * self.dist_m.shape[1] + jj)
        diff = self.pair_points(kk, jj) - self._obstacle_m[jj]
        norm = np.linalg.norm(diff, axis=1)
        coincident = norm <= _MIN_CENTRE_DIST_M
        if coincident.any():
            diff[coincident] = _perpendicular_unit(self._seg_ab[kk[coincident]])
            norm[coincident] = 1.0
        diff /= norm[:, None]
        return diff

    def closest(self) -> tuple[int, int]:
        """(k, j) of the pair with the smallest surface distance.

        Raises:
            InputError: when there is no pair (M == 0 or K == 0).
        """
        if self.dist_m.size == 0:
            raise InputError(
                f"RegionDistances.closest: no (region, obstacle) pair, shape {self.dist_m.shape}"
            )
        k, j = divmod(int(np.argmin(self.dist_m)), self.dist_m.shape[1])
        return k, j


def _gather_pairs(field: np.ndarray, flat: np.ndarray) -> np.ndarray:
    """(P, 3) rows ``flat`` (indices k M + j) of a (K, M, 3) array without copying it whole.

    ``region_distances`` builds its (K, M, 3) results as transposed views of contiguous
    (3, K, M) arrays; gathering from that base is a cheap ``take`` per component.
    """
    base = field.base
    k_count, m_count, _ = field.shape
    if (
        base is not None
        and base.shape == (3, k_count, m_count)
        and base.flags.c_contiguous
        and field.strides[2] == base.strides[0]
    ):
        return base.reshape(3, -1).take(flat, axis=1).T
    return field.reshape(-1, 3).take(flat, axis=0)


def segment_point_closest(
    a: ArrayLike, b: ArrayLike, p: ArrayLike
) -> tuple[np.ndarray, np.ndarray]:
    """Closest point to ``p`` on the segment ``a -> b`` (broadcasting over leading axes).

    Args:
        a, b: (..., 3) segment endpoints; ``a == b`` is a point (t = 0).
        p: (..., 3) query points.

    Returns:
        (t, closest): t (...) in [0, 1] and closest (..., 3) ``= a + t (b - a)``.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    p = np.asarray(p, dtype=np.float64)
    ab = b - a
    ab_sq = np.sum(ab * ab, axis=-1)
    num = np.sum((p - a) * ab, axis=-1)
    degenerate = ab_sq <= _MIN_SEGMENT_SQ_M2
    t = np.where(degenerate, 0.0, num / np.where(degenerate, 1.0, ab_sq))
    t = np.clip(t, 0.0, 1.0)
    return t, a + t[..., None] * ab


def _perpendicular_unit(axis: np.ndarray) -> np.ndarray:
    """(K, 3) unit vectors perpendicular to each row of ``axis``; +z for a zero row."""
    out = np.zeros_like(axis)
    out[:, 2] = 1.0
    norm = np.linalg.norm(axis, axis=1)
    ok = norm > 0.0
    if ok.any():
        u = axis[ok] / norm[ok, None]
        helper = np.zeros_like(u)
        helper[np.arange(u.shape[0]), np.argmin(np.abs(u), axis=1)] = 1.0
        perp = np.cross(u, helper)
        out[ok] = perp / np.linalg.norm(perp, axis=1)[:, None]
    return out


def region_distances(
    seg_a_m: ArrayLike,
    seg_b_m: ArrayLike,
    region_radius_m: ArrayLike,
    obstacles: ObstacleSet,
) -> RegionDistances:
    """Surface distance, closest point and normal of every (region, obstacle) pair.

    Args:
        seg_a_m: (K, 3) region axis start points, world, metres.
        seg_b_m: (K, 3) region axis end points, world, metres (``== seg_a_m`` for spheres).
            Passing the very same array object as ``seg_a_m`` declares every region a
            sphere and skips the segment projection (what ``RobotModel.region_segments``
            returns for an all-sphere robot).
        region_radius_m: (K,) or scalar region radii, metres.
        obstacles: M sphere obstacles, world.

    Returns:
        RegionDistances with (K, M) arrays; M == 0 gives empty (K, 0) arrays.

    Raises:
        InputError: naming the argument when a shape is wrong.
    """
    a = np.asarray(seg_a_m, dtype=np.float64)
    b = np.asarray(seg_b_m, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise InputError(f"region_distances: seg_a_m must have shape (K, 3), got {a.shape}")
    if b.shape != a.shape:
        raise InputError(f"region_distances: seg_b_m must have shape {a.shape}, got {b.shape}")
    k_count = a.shape[0]
    radius = np.asarray(region_radius_m, dtype=np.float64)
    if radius.ndim == 0:
        radius = np.full(k_count, float(radius))
    elif radius.shape != (k_count,):
        raise InputError(
            f"region_distances: region_radius_m must be a scalar or shape ({k_count},), "
            f"got {radius.shape}"
        )
    po = obstacles.position_m  # (M, 3)

    m_count = po.shape[0]
    if k_count * m_count > CLOUD_PAIRS:
        return _cloud_distances(a, b, radius, obstacles, spheres=seg_b_m is seg_a_m)
    if seg_b_m is seg_a_m:
        # The same array for both ends (RobotModel does this when every region is a sphere):
        # P_r = a, t = 0, no segment projection.
        t = np.zeros((k_count, m_count))
        p_robot = np.empty((3, k_count, m_count))
        p_robot[...] = a.T[:, :, None]
    else:
        ab = b - a  # (K, 3)
        # t = clip((P_o - a).ab / |ab|^2, 0, 1) as one (K, 3) x (3, M) product. A (near-)
        # point region has |ab| ~ 0 and then |(P_o - a).ab| <= |P_o - a| |ab|, so with the
        # floor on |ab|^2 the quotient stays finite and the clip maps it into [0, 1]; P_r ~ a
        # either way.
        inv_ab_sq = 1.0 / np.maximum(np.vecdot(ab, ab), _MIN_SEGMENT_SQ_M2)
        t = ab @ po.T
        t -= np.vecdot(a, ab)[:, None]
        t *= inv_ab_sq[:, None]
        np.maximum(t, 0.0, out=t)
        np.minimum(t, 1.0, out=t)
        # Component-major (3, K, M) work arrays: every pass is contiguous. The (K, M, 3)
        # results are transposed views of them (no copy).
        p_robot = np.multiply(ab.T[:, :, None], t)  # P_r = a + t ab
        p_robot += a.T[:, :, None]
    diff = np.subtract(p_robot, po.T[:, None, :])  # P_r - P_o
    square = diff * diff
    centre_dist = square[0] + square[1]
    centre_dist += square[2]
    np.sqrt(centre_dist, out=centre_dist)

    coincident = centre_dist <= _MIN_CENTRE_DIST_M
    if coincident.any():
        np.divide(diff, np.where(coincident, 1.0, centre_dist), out=diff)
        kk, jj = np.nonzero(coincident)
        diff[:, kk, jj] = _perpendicular_unit(b - a)[kk].T
    else:
        np.divide(diff, centre_dist, out=diff)

    dist = centre_dist  # reused in place: surface distance
    dist -= radius[:, None]
    dist -= obstacles.radius_m
    return RegionDistances(
        dist_m=dist, t=t, p_robot_m=p_robot.transpose(1, 2, 0), normal=diff.transpose(1, 2, 0)
    )


def _cloud_distances(
    a: np.ndarray, b: np.ndarray, radius: np.ndarray, obstacles: ObstacleSet, *, spheres: bool
) -> RegionDistances:
    """Distances and axis parameters of every pair, from (K, M) products only.

    With ``d = a − P_o`` the squared centre distance at parameter t is
    ``|d|² + 2t ab·d + t²|ab|²``; every term is a (K, M) matrix built from one matrix
    product, so no (K, M, 3) array is formed. Closest points and normals are left to
    :meth:`RegionDistances.pair_normals` for the few pairs that need them.
    """
    po = obstacles.position_m
    ab = b - a
    # |a − P_o|² = |a|² − 2 a·P_o + |P_o|²
    sq = a @ po.T
    sq *= -2.0
    sq += np.vecdot(a, a)[:, None]
    sq += np.vecdot(po, po)[None, :]
    if spheres:  # every region a sphere (a is b): t = 0
        t = np.zeros_like(sq)
        return _finish_cloud(sq, t, a, ab, radius, obstacles)
    ab_sq = np.vecdot(ab, ab)
    ab_po = ab @ po.T  # (K, M)
    ab_a = np.vecdot(ab, a)
    # t = clip((P_o − a)·ab / |ab|², 0, 1)
    t = ab_po - ab_a[:, None]
    t *= (1.0 / np.maximum(ab_sq, _MIN_SEGMENT_SQ_M2))[:, None]
    np.clip(t, 0.0, 1.0, out=t)
    # + 2t ab·(a − P_o) + t²|ab|²
    cross = ab_a[:, None] - ab_po
    cross *= t
    cross *= 2.0
    sq += cross
    tt = t * t
    tt *= ab_sq[:, None]
    sq += tt
    return _finish_cloud(sq, t, a, ab, radius, obstacles)


def _finish_cloud(
    sq: np.ndarray,
    t: np.ndarray,
    a: np.ndarray,
    ab: np.ndarray,
    radius: np.ndarray,
    obstacles: ObstacleSet,
) -> RegionDistances:
    """Squared centre distances (K, M) → RegionDistances of a cloud, in place."""
    po = obstacles.position_m
    np.maximum(sq, 0.0, out=sq)  # rounding can leave a tiny negative
    dist = np.sqrt(sq, out=sq)
    dist -= radius[:, None]
    dist -= obstacles.radius_m
    return RegionDistances(dist, t, seg_a_m=a, seg_ab_m=ab, obstacle_m=po)
