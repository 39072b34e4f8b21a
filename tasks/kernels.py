"""Compiled kernels of the tick's task layer: distances, influence radii, repulsion pick,
velocity-damper rows and joint bounds (numba; docs/architecture.md §2, the tick).

The per-tick work of these tasks is tiny (tens of regions x obstacles); written with numpy it
is dominated by the per-call overhead of numpy's functions. Each kernel here does one task's
arithmetic in one compiled loop, with exactly the formulas (and the order of operations) of
the numpy implementations they replace, which the tests keep as references.

The kernels are loaded from the ahead-of-time extension (``robots.aot``), or numba is
imported and they are compiled (or loaded from numba's on-disk cache, :func:`jit_kernels`),
on the first call of :func:`kernels` -- never at import, so importing ``tasks`` stays cheap (the
``veer`` command line imports it). :func:`warmup` runs every kernel once on tiny inputs of the
dtypes and layouts the tick uses; ``RobotModel`` calls it when it is built (through
``robots.kernels.warmup_all``), so no compilation happens inside a timed tick.

Conventions of every kernel: float64 arrays, C-contiguous unless said otherwise, int64
indices; outputs are written into arrays the caller allocated.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from robots import aot as _aot
from robots.kernels import register_warmup

__all__ = ["kernels", "warmup"]

# Same thresholds as tasks.geometry: below them a segment is a point, a pair coincident.
MIN_SEGMENT_SQ_M2 = 1e-20
MIN_CENTRE_DIST_M = 1e-12


# --------------------------------------------------------------------------- geometry


def _perpendicular(abx: float, aby: float, abz: float) -> tuple[float, float, float]:
    """Unit vector perpendicular to ``ab`` (+z for a zero ``ab``), as tasks.geometry."""
    norm = math.sqrt(abx * abx + aby * aby + abz * abz)
    if not norm > 0.0:
        return 0.0, 0.0, 1.0
    ux, uy, uz = abx / norm, aby / norm, abz / norm
    ax, ay, az = abs(ux), abs(uy), abs(uz)
    # u x e_i with i the first axis of least |u_i|
    if ax <= ay and ax <= az:
        px, py, pz = 0.0, uz, -uy
    elif ay <= az:
        px, py, pz = -uz, 0.0, ux
    else:
        px, py, pz = uy, -ux, 0.0
    pn = math.sqrt(px * px + py * py + pz * pz)
    return px / pn, py / pn, pz / pn


def _unit_normal(dx, dy, dz, abx, aby, abz):
    """(P_r − P_o)/|P_r − P_o| for ``d = P_r − P_o``, or a unit vector across the axis ``ab``
    for a coincident pair (tasks.geometry's rule); scalars only, so that it inlines."""
    cd = math.sqrt(dx * dx + dy * dy + dz * dz)
    if cd <= MIN_CENTRE_DIST_M:
        return _perpendicular(abx, aby, abz)
    return dx / cd, dy / cd, dz / cd


def _pair_normal(a, ab, po, t, k, j):
    """:func:`_unit_normal` of pair (k, j), from region k's closest point ``a_k + t_kj ab_k``
    to obstacle j's centre ``po_j``."""
    tk = t[k, j]
    abx, aby, abz = ab[k, 0], ab[k, 1], ab[k, 2]
    return _unit_normal(
        a[k, 0] + abx * tk - po[j, 0],
        a[k, 1] + aby * tk - po[j, 1],
        a[k, 2] + abz * tk - po[j, 2],
        abx, aby, abz,
    )  # fmt: skip


def _speed_radius(s, r0, t_react, r_max):
    """The influence radius ``min(max(s, 0) T + r0, r_max)`` for the approach speed s."""
    s = max(s, 0.0) * t_react + r0
    return min(s, r_max)


def _segment_terms(a, b, ab, ab_a, inv_ab_sq):
    """Per region k: ``ab = b - a``, ``a . ab`` and ``1 / max(|ab|^2, floor)`` (in place)."""
    for k in range(a.shape[0]):
        x = b[k, 0] - a[k, 0]
        y = b[k, 1] - a[k, 1]
        z = b[k, 2] - a[k, 2]
        ab[k, 0] = x
        ab[k, 1] = y
        ab[k, 2] = z
        ab_a[k] = a[k, 0] * x + a[k, 1] * y + a[k, 2] * z
        inv_ab_sq[k] = 1.0 / max(x * x + y * y + z * z, MIN_SEGMENT_SQ_M2)


def _dense_core(a, b, radius, po, pr, spheres, ab, dist, t, p3, n3):
    """Every (k, j): dist, t, closest point and normal; returns the flat argmin of dist.

    Args:
        a, b: (K, 3) axis endpoints; radius (K,); po (M, 3), pr (M,) obstacles.
        spheres: every region a sphere (t = 0, P_r = a).
        ab: (K, 3) out, ``b - a``; dist, t: (K, M) out; p3, n3: (3, K, M) out.
    """
    k_count = a.shape[0]
    m_count = po.shape[0]
    ab_a = np.empty(k_count)
    inv_ab_sq = np.empty(k_count)
    _segment_terms(a, b, ab, ab_a, inv_ab_sq)
    best = -1
    best_d = np.inf
    for k in range(k_count):
        ax, ay, az = a[k, 0], a[k, 1], a[k, 2]
        abx, aby, abz = ab[k, 0], ab[k, 1], ab[k, 2]
        for j in range(m_count):
            ox, oy, oz = po[j, 0], po[j, 1], po[j, 2]
            if spheres:
                tk = 0.0
                px, py, pz = ax, ay, az
            else:
                tk = (abx * ox + aby * oy + abz * oz - ab_a[k]) * inv_ab_sq[k]
                tk = min(max(tk, 0.0), 1.0)
                px = abx * tk + ax
                py = aby * tk + ay
                pz = abz * tk + az
            dx, dy, dz = px - ox, py - oy, pz - oz
            cd = math.sqrt(dx * dx + dy * dy + dz * dz)
            if cd <= MIN_CENTRE_DIST_M:
                nx, ny, nz = _perpendicular(abx, aby, abz)
            else:
                nx, ny, nz = dx / cd, dy / cd, dz / cd
            d = cd - radius[k] - pr[j]
            dist[k, j] = d
            t[k, j] = tk
            p3[0, k, j] = px
            p3[1, k, j] = py
            p3[2, k, j] = pz
            n3[0, k, j] = nx
            n3[1, k, j] = ny
            n3[2, k, j] = nz
            if d < best_d:
                best_d = d
                best = k * m_count + j
    return best


#: Pairs per block of a point cloud's summary (:func:`_cloud_core`'s ``near`` counts).
CLOUD_BLOCK = 64
#: A distance at or above this (or not a number) counts in a block's summary, so that a
#: consumer scans that block with its own finite checks.
CLOUD_FAR_LIMIT_M = 1e99


def _cloud_core(a, b, radius, po, pr, spheres, ab, dist, t, vel, r0, t_react, r_max, near):
    """Every (k, j): dist and t only (a point cloud; branch-free inner loop); with a
    summary of the cloud per block of :data:`CLOUD_BLOCK` pairs when ``near`` has columns.

    The centre distance is taken from ``P_r - P_o`` itself, as in the dense case. The
    obstacle centres are first copied component-major (3, M), so that the inner loop over
    obstacles reads contiguous memory and vectorises (about 8x faster than reading the
    (M, 3) rows); the clamps are selects that keep a NaN, as ``min(max(t, 0), 1)`` does.

    ``near`` (K, ceil(M / CLOUD_BLOCK)) int64 out, or (K, 0) for none: per block of a row,
    how many of its pairs are closer than their obstacle's reach, the largest influence
    radius its speed can give (:func:`_reach`: ``min(r0 + T |v_j|, r_max)``), plus how many
    distances are NaN or absurd (>= :data:`CLOUD_FAR_LIMIT_M`). A block of count 0 holds
    no pair any influence radius of these gains can activate, and only finite distances:
    a scan for the pairs inside their radius may skip it. The counts are taken over the
    row just written, while it is in cache (a count vectorises; a float minimum does not
    without fast-math).

    Returns:
        The flat argmin of dist when the summary gives it (the least counted distance is
        below ``min(r0, r_max)``, which every uncounted pair is at or above, and no distance
        is NaN or absurd; the first of least d in flat order, as ``np.argmin``), else -1.
    """
    k_count = a.shape[0]
    m_count = po.shape[0]
    ab_a = np.empty(k_count)
    inv_ab_sq = np.empty(k_count)
    _segment_terms(a, b, ab, ab_a, inv_ab_sq)
    soa = np.empty((3, m_count))
    for j in range(m_count):
        soa[0, j] = po[j, 0]
        soa[1, j] = po[j, 1]
        soa[2, j] = po[j, 2]
    ox, oy, oz = soa[0], soa[1], soa[2]
    n_blocks = near.shape[1]
    far = CLOUD_FAR_LIMIT_M
    near_total = 0
    bad_total = 0
    reach = np.empty(m_count if n_blocks else 0)
    if n_blocks:
        for j in range(m_count):
            vx, vy, vz = vel[j, 0], vel[j, 1], vel[j, 2]
            reach[j] = min(math.sqrt(vx * vx + vy * vy + vz * vz) * t_react + r0, r_max)
    for k in range(k_count):
        ax, ay, az = a[k, 0], a[k, 1], a[k, 2]
        abx, aby, abz = ab[k, 0], ab[k, 1], ab[k, 2]
        abk, invk, rk = ab_a[k], inv_ab_sq[k], radius[k]
        dist_k = dist[k]
        t_k = t[k]
        if spheres:
            for j in range(m_count):
                dx = ax - ox[j]
                dy = ay - oy[j]
                dz = az - oz[j]
                dist_k[j] = math.sqrt(dx * dx + dy * dy + dz * dz) - rk - pr[j]
                t_k[j] = 0.0
        else:
            for j in range(m_count):
                tk = (abx * ox[j] + aby * oy[j] + abz * oz[j] - abk) * invk
                tk = 0.0 if tk < 0.0 else tk
                tk = 1.0 if tk > 1.0 else tk
                dx = abx * tk + ax - ox[j]
                dy = aby * tk + ay - oy[j]
                dz = abz * tk + az - oz[j]
                dist_k[j] = math.sqrt(dx * dx + dy * dy + dz * dz) - rk - pr[j]
                t_k[j] = tk
        for blk_i in range(n_blocks):
            # slices indexed from 0: numba's index is then provably >= 0 (no wraparound
            # test), and the count vectorises
            o = blk_i * CLOUD_BLOCK
            e = min(o + CLOUD_BLOCK, m_count)
            blk = dist_k[o:e]
            blk_reach = reach[o:e]
            c = 0
            bad = 0
            for j in range(blk.shape[0]):
                d = blk[j]
                c += 1 if d < blk_reach[j] else 0
                bad += 0 if d < far else 1  # NaN or absurd
            near[k, blk_i] = c + bad
            near_total += c
            bad_total += bad
    if n_blocks == 0 or near_total == 0 or bad_total > 0:
        return -1
    best = -1
    best_d = np.inf
    for k in range(k_count):
        for blk_i in range(n_blocks):
            if near[k, blk_i] == 0:
                continue
            o = blk_i * CLOUD_BLOCK
            blk = dist[k, o : min(o + CLOUD_BLOCK, m_count)]
            for j in range(blk.shape[0]):
                if blk[j] < best_d:
                    best_d = blk[j]
                    best = k * m_count + o + j
    return best if best_d < min(r0, r_max) else -1


def _dense_distances(a, b, radius, po, pr, spheres, ab, dist, t, p3, n3):
    """:func:`_dense_core` on given axis endpoints a, b (K, 3)."""
    return _dense_core(a, b, radius, po, pr, spheres, ab, dist, t, p3, n3)


def _cloud_distances(a, b, radius, po, pr, spheres, ab, dist, t, vel, r0, t_react, r_max, near):
    """:func:`_cloud_core` on given axis endpoints a, b (K, 3); returns its argmin or -1."""
    return _cloud_core(a, b, radius, po, pr, spheres, ab, dist, t, vel, r0, t_react, r_max, near)


def _frame_distances(
    frames,
    ida,
    idb,
    radius,
    po,
    pr,
    spheres,
    cloud,
    a,
    ab,
    dist,
    t,
    p3,
    n3,
    vel,
    r0,
    t_react,
    r_max,
    near,
):
    """The distances with the axis endpoints gathered from frame positions in the kernel.

    ``a[k] = frames[ida[k]]`` and ``b[k] = frames[idb[k]]`` (frames (F, 3), any strides: the
    robot's live view of its frame placements); ``a`` (K, 3) is written out. ``cloud``
    selects :func:`_cloud_core` (p3, n3 unused; vel, the gains and ``near`` its summary) over
    :func:`_dense_core`; returns the flat argmin of dist (dense), or the cloud's (-1 when
    not computed).
    """
    k_count = ida.shape[0]
    b = np.empty((k_count, 3))
    for k in range(k_count):
        for c in range(3):
            a[k, c] = frames[ida[k], c]
            b[k, c] = frames[idb[k], c]
    if cloud:
        return _cloud_core(
            a, b, radius, po, pr, spheres, ab, dist, t, vel, r0, t_react, r_max, near
        )
    return _dense_core(a, b, radius, po, pr, spheres, ab, dist, t, p3, n3)


def _pair_geometry(kk, jj, t, a, ab, po, points, normals):
    """Closest points and unit normals of pairs ``(kk[i], jj[i])`` from their axis parameter.

    t: (K, M); a, ab: (K, 3); po: (M, 3); points, normals: (P, 3) out.
    """
    for i in range(kk.shape[0]):
        k = kk[i]
        j = jj[i]
        tk = t[k, j]
        px = a[k, 0] + ab[k, 0] * tk
        py = a[k, 1] + ab[k, 1] * tk
        pz = a[k, 2] + ab[k, 2] * tk
        points[i, 0] = px
        points[i, 1] = py
        points[i, 2] = pz
        dx, dy, dz = px - po[j, 0], py - po[j, 1], pz - po[j, 2]
        nx, ny, nz = _unit_normal(dx, dy, dz, ab[k, 0], ab[k, 1], ab[k, 2])
        normals[i, 0] = nx
        normals[i, 1] = ny
        normals[i, 2] = nz


def _gather3(field3, kk, jj, out):
    """out[i] = field3[:, kk[i], jj[i]] for a (3, K, M) field; out (P, 3)."""
    for i in range(kk.shape[0]):
        k = kk[i]
        j = jj[i]
        out[i, 0] = field3[0, k, j]
        out[i, 1] = field3[1, k, j]
        out[i, 2] = field3[2, k, j]


# --------------------------------------------------------------------------- repulsion


def _radius_dense(n3, vel, r0, t_react, r_max, out):
    """(K, M) influence radius ``clip(r0 + T max(0, n . v_j), r0, r_max)`` from stored normals."""
    k_count = out.shape[0]
    m_count = out.shape[1]
    for k in range(k_count):
        for j in range(m_count):
            s = n3[0, k, j] * vel[j, 0] + n3[1, k, j] * vel[j, 1] + n3[2, k, j] * vel[j, 2]
            out[k, j] = _speed_radius(s, r0, t_react, r_max)


def _reach(vel, r0, t_react, r_max):
    """(M,) the largest radius each obstacle's speed can give: min(r_max, r0 + T |v_j|)."""
    m_count = vel.shape[0]
    reach = np.empty(m_count)
    for j in range(m_count):
        v = math.sqrt(vel[j, 0] * vel[j, 0] + vel[j, 1] * vel[j, 1] + vel[j, 2] * vel[j, 2])
        reach[j] = min(v * t_react + r0, r_max)
    return reach


def _radius_sparse(dist, t, a, ab, po, vel, r0, t_react, r_max, out):
    """(K, M) radii of a cloud: r0, except pairs a moving obstacle's reach could activate."""
    reach = _reach(vel, r0, t_react, r_max)
    k_count = dist.shape[0]
    m_count = dist.shape[1]
    for k in range(k_count):
        for j in range(m_count):
            rj = reach[j]
            if rj > r0 and dist[k, j] < rj:
                nx, ny, nz = _pair_normal(a, ab, po, t, k, j)
                s = nx * vel[j, 0] + ny * vel[j, 1] + nz * vel[j, 2]
                out[k, j] = _speed_radius(s, r0, t_react, r_max)
            else:
                out[k, j] = r0


def _radius_sparse_stored(dist, n3, vel, r0, t_react, r_max, out):
    """As :func:`_radius_sparse`, the normals read from a stored (3, K, M) field."""
    reach = _reach(vel, r0, t_react, r_max)
    k_count = dist.shape[0]
    m_count = dist.shape[1]
    for k in range(k_count):
        for j in range(m_count):
            rj = reach[j]
            if rj > r0 and dist[k, j] < rj:
                s = n3[0, k, j] * vel[j, 0] + n3[1, k, j] * vel[j, 1] + n3[2, k, j] * vel[j, 2]
                out[k, j] = _speed_radius(s, r0, t_react, r_max)
            else:
                out[k, j] = r0


def _pick(dist, r_eff, d_crit):
    """The most activated pair: (flat index, s) with ``s = (d - d_crit) / (r - d_crit)``.

    The first pair of least s; when s <= 0 (full activation) the first pair of least d.
    s = inf when no pair has d < r (every activation 0). Needs r > d_crit everywhere.
    """
    m_count = dist.shape[1]
    best = 0
    s_best = np.inf
    for k in range(dist.shape[0]):
        for j in range(m_count):
            d = dist[k, j]
            r = r_eff[k, j]
            if d < r:  # else s >= 1 (r > d_crit): inactive, and only the least s matters
                s = (d - d_crit) / (r - d_crit)
                if s < s_best:
                    s_best = s
                    best = k * m_count + j
    if s_best <= 0.0:
        best_d = np.inf
        for k in range(dist.shape[0]):
            for j in range(m_count):
                if dist[k, j] < best_d:
                    best_d = dist[k, j]
                    best = k * m_count + j
    return best, s_best


def _cloud_pair_radius(d, k, j, t, a, ab, po, vel, r0, t_react, r_max):
    """One pair's radius by :func:`_radius_sparse`'s rule (its reach, then its normal)."""
    vx, vy, vz = vel[j, 0], vel[j, 1], vel[j, 2]
    rj = min(math.sqrt(vx * vx + vy * vy + vz * vz) * t_react + r0, r_max)
    if not (rj > r0 and d < rj):
        return r0
    nx, ny, nz = _pair_normal(a, ab, po, t, k, j)
    return _speed_radius(nx * vx + ny * vy + nz * vz, r0, t_react, r_max)


def _cloud_pick(dist, near, t, a, ab, po, vel, r0, t_react, r_max, d_crit):
    """:func:`_radius_sparse` then :func:`_pick` on a cloud, visiting only the blocks its
    summary counts (``near`` of :func:`_cloud_core`, taken with ``near_m >= r_max``: a
    block of count 0 has every d >= r_max >= its radius, inactive, and is finite).

    Returns:
        (flat index, s, r_eff of that pair), the same as ``_pick(dist, r_eff, d_crit)``
        with ``r_eff`` from ``_radius_sparse``; s = inf when no pair is active.
    """
    m_count = dist.shape[1]
    n_blocks = near.shape[1]
    best = 0
    s_best = np.inf
    r_best = r0
    for k in range(dist.shape[0]):
        for blk_i in range(n_blocks):
            if near[k, blk_i] == 0:
                continue
            o = blk_i * CLOUD_BLOCK
            row = dist[k, o : min(o + CLOUD_BLOCK, m_count)]
            for jj in range(row.shape[0]):
                d = row[jj]
                if not d < r_max:  # r <= r_max: inactive (or NaN)
                    continue
                j = o + jj
                if vel[j, 0] == 0.0 and vel[j, 1] == 0.0 and vel[j, 2] == 0.0:
                    r = r0  # a still obstacle's radius
                else:
                    r = _cloud_pair_radius(d, k, j, t, a, ab, po, vel, r0, t_react, r_max)
                if d < r:
                    s = (d - d_crit) / (r - d_crit)
                    if s < s_best:
                        s_best = s
                        best = k * m_count + j
                        r_best = r
    if s_best <= 0.0:
        # the first pair of least d: some d <= d_crit < r_max, so it is in a counted block
        best_d = np.inf
        for k in range(dist.shape[0]):
            for blk_i in range(n_blocks):
                if near[k, blk_i] == 0:
                    continue
                o = blk_i * CLOUD_BLOCK
                for j in range(o, min(o + CLOUD_BLOCK, m_count)):
                    if dist[k, j] < best_d:
                        best_d = dist[k, j]
                        best = k * m_count + j
        k = best // m_count
        j = best % m_count
        r_best = _cloud_pair_radius(best_d, k, j, t, a, ab, po, vel, r0, t_react, r_max)
    return best, s_best, r_best


# --------------------------------------------------------------------------- damper


def _damper_select(dist, t, r_mat, r_scalar, per_pair, cap, flat, kk, jj, d_rows, r_rows, t_rows):
    """Pairs with ``d < r_eff`` (ascending flat index), at most ``cap`` (< 0: no cap) of
    them, the closest (ties: the lower flat index); returns their count P.

    r_mat: (K, M) radii when ``per_pair``, else ignored for ``r_scalar``.
    Out (length >= P, >= cap): flat, kk, jj (int64), d_rows, r_rows, t_rows (float64).
    """
    m_count = dist.shape[1]
    p = 0
    if cap < 0:
        for k in range(dist.shape[0]):
            for j in range(m_count):
                r = r_mat[k, j] if per_pair else r_scalar
                if dist[k, j] < r:
                    flat[p] = k * m_count + j
                    p += 1
    elif cap > 0:
        # The cap closest, kept sorted by (d, flat) in flat[:p] / d_rows[:p] (insertion: a
        # scan in ascending flat index, so a tie never displaces an earlier pair).
        for k in range(dist.shape[0]):
            for j in range(m_count):
                r = r_mat[k, j] if per_pair else r_scalar
                d = dist[k, j]
                if d < r and (p < cap or d < d_rows[p - 1]):
                    i = p if p < cap else cap - 1
                    while i > 0 and d_rows[i - 1] > d:
                        d_rows[i] = d_rows[i - 1]
                        flat[i] = flat[i - 1]
                        i -= 1
                    d_rows[i] = d
                    flat[i] = k * m_count + j
                    if p < cap:
                        p += 1
        flat[:p] = np.sort(flat[:p])
    for i in range(p):
        f = flat[i]
        k = f // m_count
        j = f % m_count
        kk[i] = k
        jj[i] = j
        d_rows[i] = dist[k, j]
        r_rows[i] = r_mat[k, j] if per_pair else r_scalar
        t_rows[i] = t[k, j]
    return p


def _damper_rows(jac, normals, d_rows, r_rows, jj, vel, xi, d_safe, G, h):
    """Rows ``G_i = -n_i^T J_i``, ``h_i = xi (d_i - d_s) / (r_i - d_s) - n_i^T v_j`` for the
    first P rows of G (n_rows, n), h (n_rows,); the rest ``0 dq <= 1`` (padding)."""
    p = jac.shape[0]
    n = G.shape[1]
    for i in range(p):
        n0, n1, n2 = normals[i, 0], normals[i, 1], normals[i, 2]
        for c in range(n):
            G[i, c] = -(n0 * jac[i, 0, c] + n1 * jac[i, 1, c] + n2 * jac[i, 2, c])
        j = jj[i]
        v = n0 * vel[j, 0] + n1 * vel[j, 1] + n2 * vel[j, 2]
        h[i] = (d_rows[i] - d_safe) * (xi / (r_rows[i] - d_safe)) - v
    for i in range(p, G.shape[0]):
        for c in range(n):
            G[i, c] = 0.0
        h[i] = 1.0


# --------------------------------------------------------------------------- joint bounds


def braking_speed(a_max: float, dt_s: float, room: float) -> float:
    """Largest speed towards a position limit ``room`` away (rad, >= 0) from which a stop
    within ``a_max`` (rad/s²) at period ``dt_s`` still ends at the limit: the discrete
    braking distance, ``√(a²dt² + 2a·room) − a·dt`` (docs/architecture.md §7).

    Written once: plain Python here for the supervisor, compiled (``_braking``) for the
    joint-bounds kernel.
    """
    a_dt = a_max * dt_s
    return math.sqrt(a_dt * a_dt + 2.0 * a_max * room) - a_dt


_braking = braking_speed


def _joint_bounds(q, dq_prev, q_min, q_max, v_max, a_max, k, dt, braking, lower, upper):
    """tasks.joint_limits.JointLimits.velocity_bounds in one loop; returns False on NaN."""
    for i in range(q.shape[0]):
        qi = q[i]
        prev = dq_prev[i]
        if qi != qi or prev != prev:
            return False
        hi = max(q_max[i] - qi, 0.0)
        lo = max(qi - q_min[i], 0.0)
        reach_hi = hi * k
        reach_lo = lo * k
        if braking:
            reach_hi = min(reach_hi, _braking(a_max[i], dt, hi))
            reach_lo = min(reach_lo, _braking(a_max[i], dt, lo))
        up = min(reach_hi, v_max[i])
        down = min(reach_lo, v_max[i])
        a_dt = a_max[i] * dt
        upper[i] = min(up, max(prev + a_dt, -down))
        lower[i] = max(-down, min(prev - a_dt, up))
    return True


# --------------------------------------------------------------------------- compilation

_HELPERS = (
    "_perpendicular",
    "_unit_normal",
    "_pair_normal",
    "_speed_radius",
    "_segment_terms",
    "_dense_core",
    "_cloud_core",
    "_reach",
    "_braking",
    "_cloud_pair_radius",
)
_jitted: SimpleNamespace | None = None


def _general(x: np.ndarray, writable: bool) -> np.ndarray:
    """A strided (numba layout 'A') copy of ``x``, read-only unless ``writable``: compiled
    for it, a kernel accepts any float64/int64 array of that rank (C, F, strided, read-only
    or not) without compiling again."""
    big = np.zeros(tuple(2 * n for n in x.shape), dtype=x.dtype)
    view = big[(slice(None, None, 2),) * x.ndim]  # every axis strided: never contiguous
    view[...] = x
    view.setflags(write=writable)
    return view


def _warm_calls() -> list[tuple[str, tuple]]:
    """One call per kernel (and per branch-selecting flag) on tiny general-layout inputs."""
    ro = lambda x: _general(np.asarray(x), False)  # noqa: E731
    rw = lambda x: _general(np.asarray(x), True)  # noqa: E731
    i64 = np.int64
    a = ro([[0.0, 0.0, 0.0], [0.0, 0.0, 0.1]])
    b = ro([[0.0, 0.0, 0.0], [0.0, 0.0, 0.3]])
    po, pr, radius = ro([[0.1, 0.0, 0.0]]), ro([0.0, 0.0]), ro([0.0, 0.0])
    dist_ro, t_ro, r_ro = ro(np.full((2, 1), 0.05)), ro(np.zeros((2, 1))), ro(np.ones((2, 1)))
    n3_ro, vel = ro(np.zeros((3, 2, 1))), ro(np.zeros((1, 3)))
    kk, jj = ro(np.array([0, 1], dtype=i64)), ro(np.array([0, 0], dtype=i64))
    calls: list[tuple[str, tuple]] = []
    for spheres in (False, True):
        out = (rw(np.zeros((2, 3))), rw(np.zeros((2, 1))), rw(np.zeros((2, 1))))
        dense_out = (rw(np.zeros((3, 2, 1))), rw(np.zeros((3, 2, 1))))
        calls.append(("dense_distances", (a, b, radius, po, pr, spheres, *out, *dense_out)))
        summary = (vel, 0.15, 0.3, 0.3, rw(np.zeros((2, 1), dtype=i64)))
        calls.append(("cloud_distances", (a, b, radius, po, pr, spheres, *out, *summary)))
        for cloud in (False, True):
            ids = ro(np.array([0, 1], dtype=i64))
            frame_out = (rw(np.zeros((2, 3))), *out, *dense_out, *summary)
            calls.append(
                ("frame_distances", (a, ids, ids, radius, po, pr, spheres, cloud, *frame_out))
            )
    pair_out = (rw(np.zeros((2, 3))), rw(np.zeros((2, 3))))
    calls.append(("pair_geometry", (kk, jj, t_ro, a, ro(np.zeros((2, 3))), po, *pair_out)))
    calls.append(("gather3", (n3_ro, kk, jj, rw(np.zeros((2, 3))))))
    gains = (0.15, 0.3, 0.3)
    calls.append(("radius_dense", (n3_ro, vel, *gains, rw(np.zeros((2, 1))))))
    cloud_in = (dist_ro, t_ro, a, ro(np.zeros((2, 3))), po, vel)
    calls.append(("radius_sparse", (*cloud_in, *gains, rw(np.zeros((2, 1))))))
    calls.append(("radius_sparse_stored", (dist_ro, n3_ro, vel, *gains, rw(np.zeros((2, 1))))))
    calls.append(("pick", (dist_ro, r_ro, 0.06)))
    near_ro = ro(np.ones((2, 1), dtype=i64))
    calls.append(("cloud_pick", (dist_ro, near_ro, *cloud_in[1:], *gains, 0.06)))
    for per_pair in (False, True):
        for cap in (-1, 1):
            ints = tuple(rw(np.zeros(2, dtype=i64)) for _ in range(3))
            floats = tuple(rw(np.zeros(2)) for _ in range(3))
            calls.append(
                ("damper_select", (dist_ro, t_ro, r_ro, 0.15, per_pair, cap, *ints, *floats))
            )
    rows_in = (ro(np.zeros((2, 3, 7))), ro(np.zeros((2, 3))), ro(np.zeros(2)), ro(np.ones(2)))
    rows_out = (rw(np.zeros((3, 7))), rw(np.zeros(3)))
    calls.append(("damper_rows", (*rows_in, jj, vel, 0.5, 0.03, *rows_out)))
    limits = (ro(-np.ones(2)), ro(np.ones(2)), ro(np.ones(2)), ro(np.ones(2)))
    for braking in (False, True):
        state = (ro(np.zeros(2)), ro(np.zeros(2)))
        out2 = (rw(np.zeros(2)), rw(np.zeros(2)))
        calls.append(("joint_bounds", (*state, *limits, 1.0, 0.002, braking, *out2)))
    return calls


def _contiguous(args: tuple) -> tuple:
    """The same call with every array C-contiguous and writable (the tick's usual types)."""
    return tuple(np.array(x) if isinstance(x, np.ndarray) else x for x in args)


def jit_kernels() -> SimpleNamespace:
    """The compiled kernels, by name without the leading underscore.

    The first call imports numba, compiles every kernel (or loads it from numba's cache)
    for general array types (any layout, read-only inputs) and for C-contiguous writable
    arrays (vectorisable, and numba's fast dispatch path: a read-only array costs ~1 µs of
    Python-level typing per argument), runs each once and closes it to further
    compilation, so that a later call never compiles.
    """
    global _jitted
    if _jitted is None:
        import numba  # deferred: importing tasks must not import numba

        space = globals()
        options = {"cache": True, "nogil": True, "error_model": "numpy"}
        # Helpers first: the kernels call them through the module globals.
        for name in _HELPERS:
            space[name] = numba.njit(**options)(space[name])
        compiled = {}
        for name, args in _warm_calls():
            fn = compiled.get(name)
            if fn is None:
                fn = compiled[name] = numba.njit(**options)(space["_" + name])
            fn(*args)  # general types: any layout, read-only inputs
            fast = _contiguous(args)
            fn(*fast)  # exact match for C-contiguous writable arrays (fast path)
            if name == "frame_distances":
                # The tick's call: the robot's frame view is strided, everything else
                # C-contiguous; without its own signature the call would take the general
                # one, whose (K, M) rows are strided and whose inner loop does not vectorise.
                fn(_general(np.asarray(args[0]), True), *fast[1:])
        for name, fn in compiled.items():
            fn.disable_compile()
            space["_" + name] = fn
        _jitted = SimpleNamespace(**compiled)
    return _jitted


def kernels() -> SimpleNamespace:
    """The kernels, from the ahead-of-time extension or else :func:`jit_kernels`."""
    return _aot.kernels_of(__name__, jit_kernels)


def warmup() -> None:
    """Load (ahead of time) or compile every kernel; idempotent, call it off the tick."""
    kernels()


register_warmup(warmup)
