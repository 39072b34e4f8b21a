"""Distances between the robot's safety regions (capsules, spheres) and sphere obstacles.

A region k is a capsule: the set of points within ``r_k`` of its axis segment ``a_k -> b_k``;
a sphere region has ``a_k == b_k``. An obstacle j is a sphere of radius ``rho_j`` (a point has
``rho_j = 0``). For every pair (k, j) the closest point on the axis segment to the obstacle
centre ``P_o`` is ``P_r = a + t (b - a)``, ``t`` in [0, 1], and

    dist = |P_r - P_o| - r_k - rho_j          (surface distance, negative = penetration)
    n    = (P_r - P_o) / |P_r - P_o|          (unit, from the obstacle centre to the robot)

Every pair is computed in one compiled loop (tasks.kernels), with the formulas below.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from robots.errors import InputError
from tasks.kernels import CLOUD_BLOCK, kernels
from tasks.obstacles import ObstacleSet

__all__ = [
    "RegionDistances",
    "frame_region_distances",
    "region_distances",
    "segment_point_closest",
]

# Below these the segment is treated as a point and the pair as coincident (no division).
_MIN_SEGMENT_SQ_M2 = 1e-20
_MIN_CENTRE_DIST_M = 1e-12  # tasks.kernels.MIN_CENTRE_DIST_M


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

    __slots__ = (
        "_argmin",
        "_n3",
        "_near",
        "_near_m",
        "_normal",
        "_obstacle_m",
        "_p3",
        "_p_robot",
        "_seg_a",
        "_seg_ab",
        "dist_m",
        "t",
    )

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
        self._p3 = self._n3 = None
        self._argmin = -1
        self._near = None
        self._near_m = None

    @classmethod
    def _from_kernel(
        cls,
        dist: np.ndarray,
        t: np.ndarray,
        p3: np.ndarray | None,
        n3: np.ndarray | None,
        a: np.ndarray,
        ab: np.ndarray,
        po: np.ndarray,
        argmin: int,
        near: np.ndarray | None = None,
        influence: tuple[float, float, float] | None = None,
    ) -> RegionDistances:
        """Trusted constructor of :func:`region_distances` (shapes are right by construction).

        p3, n3: (3, K, M) component-major closest points and normals, or None (a cloud);
        near, influence: a cloud's block summary (``tasks.kernels._cloud_core``) and the
        gains it was taken with, or None.
        """
        self = cls.__new__(cls)
        self.dist_m = dist
        self.t = t
        self._p3 = p3
        self._n3 = n3
        self._p_robot = None if p3 is None else p3.transpose(1, 2, 0)
        self._normal = None if n3 is None else n3.transpose(1, 2, 0)
        self._seg_a = a
        self._seg_ab = ab
        self._obstacle_m = po
        self._argmin = argmin
        self._near = near
        self._near_m = influence
        return self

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

    def _normals3(self) -> np.ndarray:
        """(3, K, M) normals, component-major (computed on first access for a cloud)."""
        if self._n3 is None:
            self._n3 = np.ascontiguousarray(self.normal.transpose(2, 0, 1))
        return self._n3

    def near_blocks(self, r0_m: float, t_react_s: float, r_max_m: float) -> np.ndarray | None:
        """A point cloud's block summary for influence radii of these gains, or None.

        (K, ceil(M / tasks.kernels.CLOUD_BLOCK)) int64: per block of a row's pairs, how many
        are closer than their obstacle's reach ``min(r0 + T |v_j|, r_max)`` (the largest
        influence radius its speed can give, ``tasks.repulsion.influence_radius``), plus how
        many distances are NaN or absurd. A block of count 0 has no pair inside its
        influence radius and only finite distances, so a scan for the pairs inside their
        radius may skip it. None when the distances have no summary (dense, or computed
        without ``influence``) or one taken with other gains. Treat as read-only.
        """
        if self._near is None or self._near_m != (r0_m, t_react_s, r_max_m):
            return None
        return self._near

    def has_stored_normals(self) -> bool:
        """True when every pair's normal is already computed (not a lazily filled cloud)."""
        return self._normal is not None or self._seg_a is None

    def pair_points(self, kk: np.ndarray, jj: np.ndarray) -> np.ndarray:
        """(P, 3) closest points ``P_r`` of the pairs ``(kk[i], jj[i])``, metres."""
        kk, jj = _indices(kk), _indices(jj)
        out = np.empty((kk.shape[0], 3))
        if self._p_robot is not None:
            if self._p3 is None:
                self._p3 = np.ascontiguousarray(self._p_robot.transpose(2, 0, 1))
            kernels().gather3(self._p3, kk, jj, out)
            return out
        kernels().pair_geometry(
            kk, jj, self.t, self._seg_a, self._seg_ab, self._obstacle_m, out, np.empty_like(out)
        )
        return out

    def pair_normals(self, kk: np.ndarray, jj: np.ndarray) -> np.ndarray:
        """(P, 3) unit normals of the pairs ``(kk[i], jj[i])``."""
        kk, jj = _indices(kk), _indices(jj)
        out = np.empty((kk.shape[0], 3))
        if self.has_stored_normals():
            kernels().gather3(self._normals3(), kk, jj, out)
            return out
        kernels().pair_geometry(
            kk, jj, self.t, self._seg_a, self._seg_ab, self._obstacle_m, np.empty_like(out), out
        )
        return out

    def closest(self) -> tuple[int, int]:
        """(k, j) of the pair with the smallest surface distance.

        Raises:
            InputError: when there is no pair (M == 0 or K == 0).
        """
        if self.dist_m.size == 0:
            raise InputError(
                f"RegionDistances.closest: no (region, obstacle) pair, shape {self.dist_m.shape}"
            )
        best = self._argmin
        if best < 0:
            best = self._argmin = int(np.argmin(self.dist_m))
        return divmod(best, self.dist_m.shape[1])


def _writable(x: np.ndarray) -> np.ndarray:
    """``x``, or a C-contiguous copy when it is read-only or strided and small (<= 1024)."""
    if (x.flags.writeable and x.flags.c_contiguous) or x.size > 1024:
        return x
    return np.array(x)


def _indices(index: np.ndarray) -> np.ndarray:
    """``index`` as a C-contiguous int64 array (no copy when it is one)."""
    if type(index) is np.ndarray and index.dtype == np.int64:
        return index
    return np.ascontiguousarray(index, dtype=np.int64)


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


def region_distances(
    seg_a_m: ArrayLike,
    seg_b_m: ArrayLike,
    region_radius_m: ArrayLike,
    obstacles: ObstacleSet,
    *,
    influence: tuple[float, float, float] | None = None,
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
        influence: For a point cloud (more than :data:`CLOUD_PAIRS` pairs), also summarise
            which blocks of pairs an influence radius of these gains ``(r0_m, t_react_s,
            r_max_m)`` (``RepulsionParams``) can activate: see
            :meth:`RegionDistances.near_blocks`. None: no summary.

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
    # Read-only inputs (RobotModel's arrays) are copied when small: numba types a read-only
    # argument in Python (~1 µs each), a copy of a few rows costs less.
    a, b, radius = _writable(a), _writable(b), _writable(radius)
    po = obstacles.position_m  # (M, 3)
    pr = obstacles.radius_m
    m_count = po.shape[0]
    spheres = seg_b_m is seg_a_m
    kn = kernels()
    ab = np.empty((k_count, 3))
    dist = np.empty((k_count, m_count))
    t = np.empty((k_count, m_count))
    if k_count * m_count > CLOUD_PAIRS:
        near, gains = _summary(k_count, m_count, influence)
        best = kn.cloud_distances(
            a, b, radius, po, pr, spheres, ab, dist, t, obstacles.velocity_m_s, *gains, near
        )
        return RegionDistances._from_kernel(
            dist, t, None, None, a, ab, po, best, near if influence else None, gains
        )
    # Component-major (3, K, M) work arrays; the (K, M, 3) results are transposed views.
    p3 = np.empty((3, k_count, m_count))
    n3 = np.empty((3, k_count, m_count))
    best = kn.dense_distances(a, b, radius, po, pr, spheres, ab, dist, t, p3, n3)
    return RegionDistances._from_kernel(dist, t, p3, n3, a, ab, po, best)


def frame_region_distances(
    frames_m: np.ndarray,
    ids_a: np.ndarray,
    ids_b: np.ndarray,
    region_radius_m: np.ndarray,
    spheres: bool,
    obstacles: ObstacleSet,
    influence: tuple[float, float, float] | None = None,
) -> RegionDistances:
    """:func:`region_distances` with the axis endpoints read from frame positions.

    The tick's path (``RobotModel.region_distance_inputs`` gives the arguments): the
    endpoints are gathered inside the compiled kernel, so the segments are never built as
    arrays of their own. Same results as ``region_distances(frames_m[ids_a],
    frames_m[ids_b], region_radius_m, obstacles)``, bit for bit. Trusted inputs: no checks.

    Args:
        frames_m: (F, 3) frame positions, world, m (any strides).
        ids_a, ids_b: (K,) int64 rows of each region's axis start and end.
        region_radius_m: (K,) region radii, m, writable and C-contiguous.
        spheres: Every region is a sphere (``ids_a == ids_b``).
        obstacles: M sphere obstacles, world.
        influence: A point cloud's block summary gains, as in :func:`region_distances`.
    """
    k_count = ids_a.shape[0]
    po = obstacles.position_m
    m_count = po.shape[0]
    a = np.empty((k_count, 3))
    ab = np.empty((k_count, 3))
    dist = np.empty((k_count, m_count))
    t = np.empty((k_count, m_count))
    cloud = k_count * m_count > CLOUD_PAIRS
    if cloud:
        p3 = n3 = _NO_3KM
        near, gains = _summary(k_count, m_count, influence)
    else:
        p3 = np.empty((3, k_count, m_count))
        n3 = np.empty((3, k_count, m_count))
        near, gains = _NO_NEAR, _NO_GAINS
    best = kernels().frame_distances(
        frames_m, ids_a, ids_b, region_radius_m, po, obstacles.radius_m, spheres, cloud,
        a, ab, dist, t, p3, n3, obstacles.velocity_m_s, *gains, near,
    )  # fmt: skip
    if cloud:
        return RegionDistances._from_kernel(
            dist, t, None, None, a, ab, po, best, near if influence else None, gains
        )
    return RegionDistances._from_kernel(dist, t, p3, n3, a, ab, po, best)


def _summary(
    k_count: int, m_count: int, influence: tuple[float, float, float] | None
) -> tuple[np.ndarray, tuple[float, float, float]]:
    """The cloud summary's out array and gains (a (K, 0) array: none)."""
    if influence is None:
        return np.empty((k_count, 0), dtype=np.int64), _NO_GAINS
    r0, t_react, r_max = influence
    gains = (float(r0), float(t_react), float(r_max))
    return np.empty((k_count, -(-m_count // CLOUD_BLOCK)), dtype=np.int64), gains


# Stand-ins for the (3, K, M) outputs a cloud does not write, and the summary a dense
# case does not write.
_NO_3KM = np.zeros((3, 1, 1))
_NO_NEAR = np.zeros((1, 0), dtype=np.int64)
_NO_GAINS = (0.0, 0.0, 0.0)
