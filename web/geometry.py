"""Geometry the page draws: region-obstacle distances, distance colours, capsule poses.

Pure numpy, no viser, so it is tested without a browser. Distances follow the paper's
capsule/sphere model (Scoccia et al. 2024, Sec. III): the distance between a region (a
segment swept by a sphere of radius r_k) and an obstacle sphere is the segment-centre
distance minus both radii.
"""

from __future__ import annotations

import numpy as np

GREEN = (40, 180, 60)
RED = (230, 30, 30)


def closest_on_segments(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Closest points on K segments to M points.

    Args:
        a, b: Segment endpoints, (K, 3) m.
        p: Points, (M, 3) m.

    Returns:
        (K, M, 3) m: for every segment k and point m, the point of segment k nearest p[m].
    """
    ab = b - a  # (K, 3)
    denom = np.einsum("kd,kd->k", ab, ab)  # (K,)
    ap = p[None, :, :] - a[:, None, :]  # (K, M, 3)
    safe = np.where(denom > 1e-18, denom, 1.0)
    t = np.einsum("kmd,kd->km", ap, ab) / safe[:, None]
    t = np.where(denom[:, None] > 1e-18, np.clip(t, 0.0, 1.0), 0.0)
    return a[:, None, :] + t[..., None] * ab[:, None, :]


def region_distances(
    a: np.ndarray,
    b: np.ndarray,
    region_radius_m: np.ndarray,
    centers_m: np.ndarray,
    radii_m: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Smallest surface distance of every region to any obstacle sphere.

    Args:
        a, b: Region axis endpoints, (K, 3) m (``a == b`` for a sphere region).
        region_radius_m: (K,) m.
        centers_m: Obstacle centres, (M, 3) m, base frame.
        radii_m: Obstacle radii, (M,) m.

    Returns:
        ``(d, closest, nearest)``: d (K,) m (``inf`` when M == 0, negative when
        penetrating); closest (K, 3) m, the point on each region's axis nearest its closest
        obstacle; nearest (K,) int, that obstacle's index (-1 when M == 0).
    """
    k = a.shape[0]
    if centers_m.shape[0] == 0:
        return np.full(k, np.inf), (a + b) / 2.0, np.full(k, -1)
    pts = closest_on_segments(a, b, centers_m)  # (K, M, 3)
    centre_dist = np.linalg.norm(pts - centers_m[None, :, :], axis=2)  # (K, M)
    d_all = centre_dist - region_radius_m[:, None] - radii_m[None, :]
    nearest = np.argmin(d_all, axis=1)
    rows = np.arange(k)
    return d_all[rows, nearest], pts[rows, nearest], nearest


def distance_colour(d_m: float, d_safe_m: float, r0_m: float) -> tuple[int, int, int]:
    """RGB 0..255 of a region at distance ``d_m``: green at or beyond the influence radius
    ``r0_m``, red at or inside the safety distance ``d_safe_m``, linear in between."""
    if not np.isfinite(d_m) or d_m >= r0_m:
        return GREEN
    if d_m <= d_safe_m or r0_m <= d_safe_m:
        return RED
    s = (d_m - d_safe_m) / (r0_m - d_safe_m)
    return tuple(round(r + s * (g - r)) for r, g in zip(RED, GREEN, strict=True))  # type: ignore[return-value]


def z_to_vector_wxyz(v: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z) rotating +z onto the direction of ``v`` (3,).

    A zero ``v`` gives the identity.
    """
    n = float(np.linalg.norm(v))
    if n < 1e-12:
        return (1.0, 0.0, 0.0, 0.0)
    u = v / n
    w = 1.0 + u[2]
    if w < 1e-9:  # v along -z: half turn about x
        return (0.0, 1.0, 0.0, 0.0)
    q = np.array([w, -u[1], u[0], 0.0])  # (1 + z.u, z x u)
    q /= np.linalg.norm(q)
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))
