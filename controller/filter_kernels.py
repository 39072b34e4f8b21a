"""Compiled kernels of the supervisor's safety filter (numba; docs/architecture.md §7).

The filter's per-tick work -- finite checks, joint bounds, the influence radius of every
(region, obstacle) pair, the selection of the pairs inside it (capped to the closest
``max_rows``), the damper rows ``G = −n̂ᵀ J_p``, ``h``, the slack column and cap, the
pass-through check, then (only when the QP runs) ``H, f`` and the acceptance of DAQP's
answer -- is a few dozen numbers on a few spheres, and one pass over (K, M) for a point
cloud. Written with numpy it was dominated by the per-call overhead of numpy's functions;
here it is one compiled call per step, writing into the buffers ``SafetyFilter`` allocates
once.

The formulas, and their order of operations, are those of the numpy code they replace
(kept as the reference in ``tests/test_filter_kernels.py``) and of the kernels they fuse:
``tasks.kernels._joint_bounds`` (joint bounds), ``tasks.kernels._radius_dense`` /
``_radius_sparse`` / ``_radius_sparse_stored`` (``tasks.repulsion.influence_radius``),
``tasks.kernels._pair_geometry`` (pair normals) and ``robots.kernels._point_jacobians`` (the
batched region point Jacobian). They are written again here rather than called, because a
cached numba function that calls another module's kernel is not recompiled when that module
changes; the tests compare this module with those kernels on every run.

Finite checks: a vector counts as finite when the sum of its squares is (as
``controller.safety_filter._finite`` did with ``x · x``): NaN/inf, or a magnitude beyond
~1e154 that no joint velocity, distance or radius has, fails it (failing safe).

The tick calls ``fill_fixed``: ``fill`` with the filter's fixed arrays (workspace, indices,
``data.J``, the frame positions, scratch) read by address from one int64 vector, since
numba's dispatch costs ~0.1 µs per argument; when the proposal does not pass it also writes
``H, f`` from ``data.J`` and the tool's position (no Python call for the objective).

The kernels are loaded from the ahead-of-time extension (``robots.aot``), or compiled by
numba (:func:`jit_kernels`), on the first :func:`kernels` call; :func:`warmup` is registered
with ``robots.kernels`` so that it runs when a ``RobotModel`` is built, never inside a timed
tick.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from robots import aot as _aot
from robots.kernels import register_warmup

# Shared helpers, compiled in here too (_pair_normal calls tasks.kernels' compiled
# _unit_normal through that module's globals: kernels() below has it compile first).
from tasks.kernels import CLOUD_BLOCK, _pair_normal, _speed_radius

__all__ = [
    "CODE_BAD_RADIUS",
    "CODE_BAD_REGION",
    "CODE_BAD_SHAPE",
    "CODE_BAD_T",
    "CODE_NON_FINITE",
    "CODE_NON_FINITE_BOX",
    "FLAG_CHECK",
    "FLAG_OBJECTIVE",
    "FLAG_ROWS",
    "FLAG_STORED_NORMALS",
    "F_BRAKING",
    "F_D_MARGIN",
    "F_K_POSITION",
    "F_MU",
    "F_R0",
    "F_R_MAX",
    "F_R_SCALAR",
    "F_SIZE",
    "F_SLACK_MAX",
    "F_TOL",
    "F_T_REACT",
    "F_W",
    "F_XI",
    "RADIUS_DENSE",
    "RADIUS_GIVEN",
    "RADIUS_SCALAR",
    "RADIUS_SPARSE",
    "RADIUS_SPARSE_STORED",
    "kernels",
    "warmup",
]

# Entries of ``ip`` before the robot's frame ids: K_robot, E, rows, the tool's row in the
# positions (-1: the objective is not computed in the kernel).
_IP_HEAD = 4

# The still-cloud scan's block of pairs, and the |d − r| below which a squared gap cannot
# overflow a sum over any cloud (1e200 × 1e100 pairs is still finite).
_BLOCK = CLOUD_BLOCK  # the pairs of a cloud summary's block
_HUGE = 1e100

# Slots of the float parameter vector ``fp`` (float64, F_SIZE).
F_XI = 0  # damper gain ξ, m/s
F_D_MARGIN = 1  # d_s + margin, m
F_TOL = 2  # pass-through tolerance
F_SLACK_MAX = 3  # largest slack, m/s
F_R0 = 4  # influence radius of a still obstacle, m
F_T_REACT = 5  # reaction time, s
F_R_MAX = 6  # largest influence radius, m
F_K_POSITION = 7  # gamma / dt of the joint limits, 1/s
F_BRAKING = 8  # 1.0: braking bound on
F_R_SCALAR = 9  # the one influence radius of RADIUS_SCALAR, m
F_MU = 10  # weight μ of ‖q̇ − q̇_law‖²
F_W = 11  # the six residual weights W of the tool's rows (F_W .. F_W + 5)
F_SIZE = 17

# Bits and fields of the kernel's ``flags``.
FLAG_ROWS = 1  # there are obstacles: build damper rows
FLAG_CHECK = 2  # run the pass-through check (no lock rows follow)
FLAG_STORED_NORMALS = 4  # pair normals from the stored (3, K, M) field, else from geometry
_RADIUS_SHIFT = 3
#: With FLAG_CHECK: when the proposal does not pass, write ``H, f`` (the tool Jacobian from
#: ``J`` and the tool's position ``pos[ip[3]]``) into the workspace.
FLAG_OBJECTIVE = 64
RADIUS_SCALAR = 0  # one radius fp[F_R_SCALAR] for every pair
RADIUS_GIVEN = 1  # a (K, M) radius matrix
RADIUS_DENSE = 2  # computed, every pair (tasks.kernels._radius_dense)
RADIUS_SPARSE_STORED = 3  # computed for the reachable pairs, stored normals
RADIUS_SPARSE = 4  # computed for the reachable pairs, normals from the geometry

# Negative return codes of ``fill`` (>= 0: 2 p + passed).
CODE_NON_FINITE = -1  # a non-finite input, the joint box unknown (fallback: zeros)
CODE_NON_FINITE_BOX = -2  # a non-finite input, the joint box known (fallback: its point)
CODE_BAD_SHAPE = -3  # an array of the wrong shape
CODE_BAD_REGION = -4  # a selected pair's region is not one of the robot's
CODE_BAD_T = -5  # a selected pair's axis parameter is outside [0, 1]
CODE_BAD_RADIUS = -6  # an influence radius <= d_s + margin (worst r − d_m in fwork[0])


# --------------------------------------------------------------------------- helpers


def _sumsq(x):
    """Sum of squares of a 1-D array, four partial sums (only its finiteness is used)."""
    s0 = s1 = s2 = s3 = 0.0
    n = x.shape[0]
    i = 0
    while i + 4 <= n:
        s0 += x[i] * x[i]
        s1 += x[i + 1] * x[i + 1]
        s2 += x[i + 2] * x[i + 2]
        s3 += x[i + 3] * x[i + 3]
        i += 4
    while i < n:
        s0 += x[i] * x[i]
        i += 1
    return (s0 + s1) + (s2 + s3)


def _select(cand_f, cand_d, cand_r, count, cap, heap):
    """Keep the ``cap`` closest of ``count`` candidates (ties: the lower flat index), in
    ascending flat index, compacted into the first entries; returns how many.

    The candidates are in ascending flat index; heap: (cap,) int64 scratch.
    """
    if count <= cap:
        return count
    if cap <= 0:
        return 0
    # max-heap of candidate indices keyed by (d, index)
    size = 0
    for i in range(count):
        d = cand_d[i]
        if size < cap:
            m = size
            while m > 0:
                parent = (m - 1) >> 1
                top = heap[parent]
                if cand_d[top] < d or (cand_d[top] == d and top < i):
                    heap[m] = top
                    m = parent
                else:
                    break
            heap[m] = i
            size += 1
        elif d < cand_d[heap[0]]:
            m = 0
            while True:
                child = 2 * m + 1
                if child >= size:
                    break
                c1 = heap[child]
                if child + 1 < size:
                    c2 = heap[child + 1]
                    if cand_d[c1] < cand_d[c2] or (cand_d[c1] == cand_d[c2] and c1 < c2):
                        child += 1
                        c1 = c2
                if d < cand_d[c1] or (d == cand_d[c1] and i < c1):
                    heap[m] = c1
                    m = child
                else:
                    break
            heap[m] = i
    # ascending index (insertion sort, cap entries), then compact
    for a in range(1, cap):
        v = heap[a]
        m = a
        while m > 0 and heap[m - 1] > v:
            heap[m] = heap[m - 1]
            m -= 1
        heap[m] = v
    for a in range(cap):
        i = heap[a]
        cand_f[a] = cand_f[i]
        cand_d[a] = cand_d[i]
        cand_r[a] = cand_r[i]
    return cap


def _uniform_exact(dist, r_one, cand_f, cand_d, cand_r, out):
    """The still cloud's pairs inside ``r_one`` and the sum of squares of ``d − r_one``
    (into ``out[0]``) in the order of the original loop: four pairs at a time, four
    partial sums. Returns the candidates' count."""
    k_count, m_count = dist.shape
    s0 = s1 = s2 = s3 = 0.0
    count = 0
    for k in range(k_count):
        base = k * m_count
        j = 0
        while j + 4 <= m_count:
            g0 = dist[k, j] - r_one
            g1 = dist[k, j + 1] - r_one
            g2 = dist[k, j + 2] - r_one
            g3 = dist[k, j + 3] - r_one
            s0 += g0 * g0
            s1 += g1 * g1
            s2 += g2 * g2
            s3 += g3 * g3
            if g0 < 0.0 or g1 < 0.0 or g2 < 0.0 or g3 < 0.0:
                for jj in range(j, j + 4):
                    d = dist[k, jj]
                    if d - r_one < 0.0:
                        cand_f[count] = base + jj
                        cand_d[count] = d
                        cand_r[count] = r_one
                        count += 1
            j += 4
        while j < m_count:
            d = dist[k, j]
            g = d - r_one
            s0 += g * g
            if g < 0.0:
                cand_f[count] = base + j
                cand_d[count] = d
                cand_r[count] = r_one
                count += 1
            j += 1
    out[0] = (s0 + s1) + (s2 + s3)
    return count


def _joint_box(q, dq_prev, lim, k_pos, dt, braking, lower, upper):
    """tasks.kernels._joint_bounds (tasks.joint_limits.JointLimits.velocity_bounds):
    lim rows q_min, q_max, v_max, a_max."""
    for i in range(q.shape[0]):
        qi = q[i]
        prev = dq_prev[i]
        a_max = lim[3, i]
        v_max = lim[2, i]
        hi = max(lim[1, i] - qi, 0.0)
        lo = max(qi - lim[0, i], 0.0)
        reach_hi = hi * k_pos
        reach_lo = lo * k_pos
        if braking:
            a_dt = a_max * dt
            reach_hi = min(reach_hi, math.sqrt(a_dt * a_dt + 2.0 * a_max * hi) - a_dt)
            reach_lo = min(reach_lo, math.sqrt(a_dt * a_dt + 2.0 * a_max * lo) - a_dt)
        up = min(reach_hi, v_max)
        down = min(reach_lo, v_max)
        a_dt = a_max * dt
        upper[i] = min(up, max(prev + a_dt, -down))
        lower[i] = max(-down, min(prev - a_dt, up))


def _row_passes(dq, C, bupper, blower, p, e, tol):
    """The proposal within ``tol`` of the joint box (``blower/bupper[:n]``), of the damper
    rows ``C[:p]`` and of the lock rows ``C[p:p+e]`` (``bupper[n+1:]``)."""
    n = dq.shape[0]
    for i in range(n):
        v = dq[i]
        if not (v >= blower[i] - tol and v <= bupper[i] + tol):
            return False
    o = n + 1
    for i in range(p + e):
        s = 0.0
        for c in range(n):
            s += C[i, c] * dq[c]
        v = s - bupper[o + i]
        if i < p:
            if not v <= tol:
                return False
        elif not abs(v) <= tol:
            return False
    return True


# --------------------------------------------------------------------------- kernels


def _fill_views(
    dq_law, q, dq_prev, dt, lim, fp, ip, support, J, pos,
    dist, t, r_mat, flags, n3, seg_a, seg_ab, po, vel, near,
    C, bupper, blower, dterm, iwork, fwork, tsup, Jt, H, fvec,
):  # fmt: skip
    """One tick's joint box, damper rows, slack column and cap (and pass-through check, and
    the objective when the proposal does not pass).

    Args:
        dq_law, q, dq_prev: (n,) proposal rad/s, positions rad, previous command rad/s.
        dt: control period, s.
        lim: (4, n) q_min, q_max, v_max, a_max. fp: (F_SIZE,) float parameters.
        ip: int64 ``[K_robot, E, rows, frame_ids (E), ia (K_robot), ib (K_robot)]``.
        support: (E, n) 1 where joint c moves endpoint e. J: (6, n) ``data.J``.
        pos: (F, 3) frame positions ``frame_ids`` indexes.
        dist, t: (K, M) distances m, axis parameters. r_mat: (K, M) radii (RADIUS_GIVEN).
        flags: FLAG_* bits | radius mode << 3.
        n3: (3, K, M) stored normals (FLAG_STORED_NORMALS, RADIUS_DENSE, _SPARSE_STORED).
        seg_a, seg_ab: (K, 3) axis starts and ``b − a``; po: (M, 3) obstacle centres.
        vel: (M, 3) obstacle velocities, m/s.
        near: a point cloud's block summary taken with this filter's gains
            (``RegionDistances.near_blocks``; radius modes RADIUS_SPARSE and _SPARSE_STORED
            only), or (K, 0): the scans then skip the blocks it does not count.
        C: (max_rows + 3, n + 1) out rows [G | slack column]. bupper, blower: (n + 1 + rows,)
            out: the joint box in [:n], the slack box in [n], the rows' h in [n + 1:].
        dterm: (max_rows + 3,) out: each row's ξ (d − d_m)/(r − d_m).
        iwork: int64 scratch, >= K M + max_rows: the candidate pairs' flat indices, then
            the kept pairs' (in ascending order, iwork[:p]).
        fwork: float64 scratch, >= 1 + M + 2 K M.
        tsup: (n,) 1 where joint c moves the tool. Jt: (6, n) out: the tool Jacobian.
        H, fvec: (n + 1, n + 1), (n + 1,) out (FLAG_OBJECTIVE, not passed): ``H[:n, :n]``,
            ``f[:n]`` as :func:`_objective` writes them from the tool Jacobian ``Jt``.

    Returns:
        ``2 p + passed`` (p damper rows; passed: FLAG_CHECK and the proposal holds every
        constraint within fp[F_TOL]), or a negative CODE_* (CODE_BAD_REGION, CODE_BAD_T:
        p in fwork[0]; CODE_BAD_RADIUS: the least r − d_m in fwork[0]).
    """
    n = q.shape[0]
    if dq_law.shape[0] != n or dq_prev.shape[0] != n or lim.shape[1] != n or J.shape[1] != n:
        return CODE_BAD_SHAPE
    # ---- finite inputs and the joint box
    box = math.isfinite(dt) and dt > 0.0
    box = box and math.isfinite(_sumsq(q)) and math.isfinite(_sumsq(dq_prev))
    if not box:
        return CODE_NON_FINITE
    _joint_box(q, dq_prev, lim, fp[F_K_POSITION], dt, fp[F_BRAKING] != 0.0, blower, bupper)
    bupper[n] = 0.0  # no damper row, no slack
    blower[n] = 0.0
    if not math.isfinite(_sumsq(dq_law)):
        return CODE_NON_FINITE_BOX
    p = 0
    if flags & FLAG_ROWS:
        k_count = dist.shape[0]
        m_count = dist.shape[1]
        km = k_count * m_count
        rmode = (flags >> _RADIUS_SHIFT) & 7
        stored = (flags & FLAG_STORED_NORMALS) != 0
        cap = C.shape[0] - 3
        if t.shape[0] != k_count or t.shape[1] != m_count:
            return CODE_BAD_SHAPE
        if vel.shape[0] != m_count or vel.shape[1] != 3:
            return CODE_BAD_SHAPE
        if rmode == RADIUS_GIVEN and (r_mat.shape[0] != k_count or r_mat.shape[1] != m_count):
            return CODE_BAD_SHAPE
        if stored or rmode == RADIUS_DENSE or rmode == RADIUS_SPARSE_STORED:
            if n3.shape[0] != 3 or n3.shape[1] != k_count or n3.shape[2] != m_count:
                return CODE_BAD_SHAPE
        if not stored or rmode == RADIUS_SPARSE:
            if seg_a.shape[0] < k_count or seg_ab.shape[0] < k_count or po.shape[0] < m_count:
                return CODE_BAD_SHAPE
        if fwork.shape[0] < 1 + m_count + 2 * km or iwork.shape[0] < km + max(cap, 0):
            return CODE_BAD_SHAPE
        r0, t_react, r_max = fp[F_R0], fp[F_T_REACT], fp[F_R_MAX]
        reach = fwork[1 : 1 + m_count]
        cand_d = fwork[1 + m_count : 1 + m_count + km]
        cand_r = fwork[1 + m_count + km : 1 + m_count + 2 * km]
        cand_f = iwork[:km]
        # ---- every pair: its radius (tasks.repulsion.influence_radius' case), the gap
        # d − r (finite?) and the candidates d < r, in ascending flat index
        sparse = rmode == RADIUS_SPARSE or rmode == RADIUS_SPARSE_STORED
        one = sparse or rmode == RADIUS_SCALAR
        uniform = rmode == RADIUS_SCALAR  # one radius for every pair
        r_one = fp[F_R_SCALAR] if uniform else r0
        vsum = 0.0  # the velocities' sum of squares (finite check), in obstacle order
        have_vsum = False
        if sparse:
            # the largest radius obstacle j's speed can give (tasks.kernels._reach); a still
            # obstacle's (v = 0, no square root) is the same for all; vsum on the way
            uniform = True
            any_still = False
            r_still = min(0.0 * t_react + r0, r_max)
            for j in range(m_count):
                vx, vy, vz = vel[j, 0], vel[j, 1], vel[j, 2]
                v2 = vx * vx + vy * vy + vz * vz
                vsum += v2
                if v2 == 0.0:
                    rj = r_still
                    any_still = True
                else:
                    v = math.sqrt(v2)
                    rj = min(v * t_react + r0, r_max)
                    if rj > r0 or not v == v:
                        uniform = False
                reach[j] = rj
            if any_still and r_still > r0:
                uniform = False
            have_vsum = True
        elif one:
            for j in range(m_count):
                reach[j] = r_one
        # a cloud's block summary (taken with these gains: the caller checks): a block it
        # does not count has every d >= its obstacles' reach >= their radii, all finite
        summary = sparse and near.shape[1] > 0
        if summary and (near.shape[0] != k_count or near.shape[1] * _BLOCK < m_count):
            return CODE_BAD_SHAPE
        s0 = s1 = s2 = s3 = 0.0
        count = 0
        if uniform:
            # Every pair's radius is r_one (a scalar, or a cloud of still points): the hot
            # loop of a point cloud. Blocks of _BLOCK pairs are counted first, branch-free
            # (a loop the compiler vectorises): how many are inside r_one, how many have
            # |d − r_one| >= _HUGE or NaN; only a block with a pair inside is scanned again
            # for its candidates. With every |d − r_one| < _HUGE the sum of squares the
            # finite check reads is finite; otherwise the exact loop runs instead.
            huge = 0
            for k in range(k_count):
                base = k * m_count
                row = dist[k]
                n_blocks = m_count // _BLOCK
                for b in range(n_blocks):
                    if summary and near[k, b] == 0:
                        continue  # no pair inside any radius, all finite (the summary)
                    o = b * _BLOCK
                    inside = 0
                    for i in range(_BLOCK):
                        g = row[o + i] - r_one
                        inside += 1 if g < 0.0 else 0
                        huge += 0 if abs(g) < _HUGE else 1
                    if inside:
                        for jj in range(o, o + _BLOCK):
                            d = row[jj]
                            if d - r_one < 0.0:
                                cand_f[count] = base + jj
                                cand_d[count] = d
                                cand_r[count] = r_one
                                count += 1
                for jj in range(n_blocks * _BLOCK, m_count):
                    if summary and near[k, n_blocks] == 0:
                        break
                    d = row[jj]
                    g = d - r_one
                    huge += 0 if abs(g) < _HUGE else 1
                    if g < 0.0:
                        cand_f[count] = base + jj
                        cand_d[count] = d
                        cand_r[count] = r_one
                        count += 1
            if huge:
                count = _uniform_exact(dist, r_one, cand_f, cand_d, cand_r, fwork)
                s0 = fwork[0]
        elif one:
            # A pair can have d < r only when d < reach[j] (>= its radius, r0 if it is not
            # computed). The hot loop of a point cloud tests that, four pairs at a time, four
            # partial sums of (d − reach)² (finite iff every d is: reach is finite); the
            # pairs it lets through get their radius as influence_radius computes it.
            for k in range(k_count):
                base = k * m_count
                for bi in range(near.shape[1] if summary else 1):
                    if summary and near[k, bi] == 0:
                        continue  # no pair inside its reach, all finite (the summary)
                    j = bi * _BLOCK if summary else 0
                    j_end = min(j + _BLOCK, m_count) if summary else m_count
                    while j < j_end:
                        if j + 4 <= j_end:
                            g0 = dist[k, j] - reach[j]
                            g1 = dist[k, j + 1] - reach[j + 1]
                            g2 = dist[k, j + 2] - reach[j + 2]
                            g3 = dist[k, j + 3] - reach[j + 3]
                            s0 += g0 * g0
                            s1 += g1 * g1
                            s2 += g2 * g2
                            s3 += g3 * g3
                            width = 4
                            hit = g0 < 0.0 or g1 < 0.0 or g2 < 0.0 or g3 < 0.0
                        else:
                            g0 = dist[k, j] - reach[j]
                            s0 += g0 * g0
                            width = 1
                            hit = g0 < 0.0
                        if hit:
                            for jj in range(j, j + width):
                                d = dist[k, jj]
                                rj = reach[jj]
                                if not d - rj < 0.0:
                                    continue
                                if not sparse:
                                    r = rj
                                elif rj > r0 and d < rj:
                                    if rmode == RADIUS_SPARSE:
                                        nx, ny, nz = _pair_normal(seg_a, seg_ab, po, t, k, jj)
                                    else:
                                        nx, ny, nz = n3[0, k, jj], n3[1, k, jj], n3[2, k, jj]
                                    s = nx * vel[jj, 0] + ny * vel[jj, 1] + nz * vel[jj, 2]
                                    r = _speed_radius(s, r0, t_react, r_max)
                                else:
                                    r = r0
                                g = d - r
                                s1 += g * g
                                if g < 0.0:
                                    cand_f[count] = base + jj
                                    cand_d[count] = d
                                    cand_r[count] = r
                                    count += 1
                        j += width
        else:
            for k in range(k_count):
                base = k * m_count
                for j in range(m_count):
                    d = dist[k, j]
                    if rmode == RADIUS_GIVEN:
                        r = r_mat[k, j]
                    elif rmode == RADIUS_DENSE:
                        s = (
                            n3[0, k, j] * vel[j, 0]
                            + n3[1, k, j] * vel[j, 1]
                            + n3[2, k, j] * vel[j, 2]
                        )
                        r = _speed_radius(s, r0, t_react, r_max)
                    else:
                        r = r0
                    g = d - r
                    if j & 1:
                        s1 += g * g
                    else:
                        s0 += g * g
                    if g < 0.0:
                        cand_f[count] = base + j
                        cand_d[count] = d
                        cand_r[count] = r
                        count += 1
        if not have_vsum:
            for j in range(m_count):
                vsum += vel[j, 0] * vel[j, 0] + vel[j, 1] * vel[j, 1] + vel[j, 2] * vel[j, 2]
        if not (math.isfinite((s0 + s1) + (s2 + s3)) and math.isfinite(vsum)):
            return CODE_NON_FINITE_BOX
        p = _select(cand_f, cand_d, cand_r, count, cap, iwork[km : km + max(cap, 0)])
        # ---- the pairs' Jacobians must exist (robots.kernels._point_jacobians' checks)
        n_regions = ip[0]
        fwork[0] = p
        for i in range(p):
            k = cand_f[i] // m_count
            if k < 0 or k >= n_regions:
                return CODE_BAD_REGION
        for i in range(p):
            f = cand_f[i]
            tk = t[f // m_count, f % m_count]
            if not (tk >= 0.0 and tk <= 1.0):
                return CODE_BAD_T
        d_m = fp[F_D_MARGIN]
        worst = math.inf
        for i in range(p):
            worst = min(worst, cand_r[i] - d_m)
        if p and not worst > 0.0:
            fwork[0] = worst
            return CODE_BAD_RADIUS
        # ---- the rows
        e_count = ip[1]
        xi = fp[F_XI]
        room_min = math.inf
        any_soft = False
        hsum = 0.0
        o = n + 1
        for i in range(p):
            f = cand_f[i]
            k = f // m_count
            j = f % m_count
            d = cand_d[i]
            r = cand_r[i]
            tk = t[k, j]
            if stored:
                n0, n1, n2 = n3[0, k, j], n3[1, k, j], n3[2, k, j]
            else:
                n0, n1, n2 = _pair_normal(seg_a, seg_ab, po, t, k, j)
            ea = ip[_IP_HEAD + e_count + k]
            eb = ip[_IP_HEAD + e_count + n_regions + k]
            fa = ip[_IP_HEAD + ea]
            fb = ip[_IP_HEAD + eb]
            pax, pay, paz = pos[fa, 0], pos[fa, 1], pos[fa, 2]
            pbx, pby, pbz = pos[fb, 0], pos[fb, 1], pos[fb, 2]
            for c in range(n):
                wx, wy, wz = J[3, c], J[4, c], J[5, c]
                sa = support[ea, c]
                jx = (J[0, c] + (wy * paz - wz * pay)) * sa
                jy = (J[1, c] + (wz * pax - wx * paz)) * sa
                jz = (J[2, c] + (wx * pay - wy * pax)) * sa
                if ea != eb:
                    sb = support[eb, c]
                    bx = (J[0, c] + (wy * pbz - wz * pby)) * sb
                    by = (J[1, c] + (wz * pbx - wx * pbz)) * sb
                    bz = (J[2, c] + (wx * pby - wy * pbx)) * sb
                    jx = (bx - jx) * tk + jx
                    jy = (by - jy) * tk + jy
                    jz = (bz - jz) * tk + jz
                C[i, c] = -(n0 * jx + n1 * jy + n2 * jz)
            soft = d >= d_m
            C[i, n] = -1.0 if soft else 0.0
            h0 = (d - d_m) * xi / (r - d_m)
            dterm[i] = h0
            if soft:
                room_min = min(room_min, (d - d_m) / dt - h0)
                any_soft = True
            h = h0 - (n0 * vel[j, 0] + n1 * vel[j, 1] + n2 * vel[j, 2])
            hsum += h * h
            bupper[o + i] = h
        if any_soft:
            slack_max = fp[F_SLACK_MAX]
            bupper[n] = room_min if room_min < slack_max else slack_max
        if not math.isfinite(hsum):
            return CODE_NON_FINITE_BOX
    passed = 0
    if flags & FLAG_CHECK and _row_passes(dq_law, C, bupper, blower, p, 0, fp[F_TOL]):
        passed = 1
    if passed == 0 and flags & FLAG_OBJECTIVE:
        _tool_jacobian(J, pos, ip[3], tsup, Jt)
        _objective_views(Jt, fp[F_W : F_W + 6], fp[F_MU], dq_law, H, fvec)
    return 2 * p + passed


def _tool_jacobian(J, pos, row, tsup, Jt):
    """The tool point's (6, n) Jacobian, world axes, from ``data.J`` (``J_v + ω × p``, as
    robots.kernels._point_jacobians writes a point's) and the tool's position ``pos[row]``."""
    px, py, pz = pos[row, 0], pos[row, 1], pos[row, 2]
    for c in range(J.shape[1]):
        wx, wy, wz = J[3, c], J[4, c], J[5, c]
        sa = tsup[c]
        Jt[0, c] = (J[0, c] + (wy * pz - wz * py)) * sa
        Jt[1, c] = (J[1, c] + (wz * px - wx * pz)) * sa
        Jt[2, c] = (J[2, c] + (wx * py - wy * px)) * sa
        Jt[3, c] = wx * sa
        Jt[4, c] = wy * sa
        Jt[5, c] = wz * sa


def _layout(n, e_count, rows):
    """Offsets in the workspace ``ws`` of lim (4, n), fp (F_SIZE,), support (E, n),
    C (rows, n + 1), bupper (m,), blower (m,), dterm (rows,), tsup (n,), Jt (6, n),
    H (n + 1, n + 1), f (n + 1,) with m = n + 1 + rows, and its size: (o_fp, o_support, o_C,
    o_bupper, o_blower, o_dterm, o_tsup, o_Jt, o_H, o_f, size)."""
    m = n + 1 + rows
    o_fp = 4 * n
    o_support = o_fp + F_SIZE
    o_c = o_support + e_count * n
    o_bupper = o_c + rows * (n + 1)
    o_blower = o_bupper + m
    o_dterm = o_blower + m
    o_tsup = o_dterm + rows
    o_jt = o_tsup + n
    o_h = o_jt + 6 * n
    o_f = o_h + (n + 1) * (n + 1)
    return (
        o_fp, o_support, o_c, o_bupper, o_blower, o_dterm, o_tsup, o_jt, o_h, o_f, o_f + n + 1
    )  # fmt: skip


def _fill(
    dq_law, q, dq_prev, dt, ws, ip, J, pos, dist, t, r_mat, flags, n3, seg_a, seg_ab, po,
    vel, iwork, fwork, near,
):  # fmt: skip
    """:func:`_fill_ws` (the kernel callable from Python)."""
    return _fill_ws(
        dq_law, q, dq_prev, dt, ws, ip, J, pos, dist, t, r_mat, flags, n3, seg_a, seg_ab, po,
        vel, iwork, fwork, near,
    )  # fmt: skip


def _fill_ws(
    dq_law, q, dq_prev, dt, ws, ip, J, pos, dist, t, r_mat, flags, n3, seg_a, seg_ab, po,
    vel, iwork, fwork, near,
):  # fmt: skip
    """:func:`_fill_views` on the filter's one workspace ``ws`` (float64, laid out by
    :func:`_layout` from n, ``ip[1]`` = E and ``ip[2]`` = rows): seven arrays passed as one,
    numba's call costs per argument."""
    n = q.shape[0]
    e_count = ip[1]
    rows = ip[2]
    o_fp, o_sup, o_c, o_bu, o_bl, o_dt, o_ts, o_jt, o_h, o_f, size = _layout(n, e_count, rows)
    if ws.shape[0] != size:
        return CODE_BAD_SHAPE
    if flags & FLAG_OBJECTIVE and not (ip[3] >= 0 and ip[3] < pos.shape[0]):
        return CODE_BAD_SHAPE
    m = n + 1 + rows
    return _fill_views(
        dq_law, q, dq_prev, dt, ws[:o_fp].reshape((4, n)), ws[o_fp:o_sup], ip,
        ws[o_sup:o_c].reshape((e_count, n)), J, pos, dist, t, r_mat, flags, n3, seg_a, seg_ab,
        po, vel, near, ws[o_c:o_bu].reshape((rows, n + 1)), ws[o_bu : o_bu + m],
        ws[o_bl : o_bl + m], ws[o_dt : o_dt + rows], iwork, fwork, ws[o_ts:o_jt],
        ws[o_jt:o_h].reshape((6, n)), ws[o_h:o_f].reshape((n + 1, n + 1)), ws[o_f : o_f + n + 1],
    )  # fmt: skip


# Slots of ``fx``, the addresses and sizes of the filter's fixed arrays (int64): the tick's
# kernel reads them through these instead of taking them as six arguments.
X_WS, X_WS_SIZE, X_IP, X_IP_SIZE, X_J, X_POS, X_POS_ROWS, X_POS_STRIDE = range(8)
X_IWORK, X_IWORK_SIZE, X_FWORK, X_FWORK_SIZE = range(8, 12)
X_SIZE = 12
# Arrays over an address, numba functions set by kernels() (_pointer_helpers).
_carray_f64 = _carray_i64 = _farray_f64 = _carray2_f64 = None


def _fill_fixed(
    dq_law, q, dq_prev, dt, fx, dist, t, r_mat, flags, n3, seg_a, seg_ab, po, vel, near
):  # fmt: skip
    """:func:`_fill` with the fixed arrays (workspace, ``ip``, ``data.J`` (6, n) Fortran
    order, the frame positions (rows of ``fx[X_POS_STRIDE]`` float64, the position in the
    first three), ``iwork``, ``fwork``) given by address in ``fx``: numba's call costs per
    argument. The caller keeps those arrays alive and ``fx`` up to date."""
    n = q.shape[0]
    ws = _carray_f64(fx[X_WS], fx[X_WS_SIZE])
    ip = _carray_i64(fx[X_IP], fx[X_IP_SIZE])
    J = _farray_f64(fx[X_J], n)
    pos = _carray2_f64(fx[X_POS], fx[X_POS_ROWS], fx[X_POS_STRIDE])
    iwork = _carray_i64(fx[X_IWORK], fx[X_IWORK_SIZE])
    fwork = _carray_f64(fx[X_FWORK], fx[X_FWORK_SIZE])
    return _fill_ws(
        dq_law, q, dq_prev, dt, ws, ip, J, pos, dist, t, r_mat, flags, n3, seg_a, seg_ab, po,
        vel, iwork, fwork, near,
    )  # fmt: skip


def _pointer_helpers(numba):
    """``_carray_f64``, ``_carray_i64``, ``_farray_f64``, ``_carray2_f64``: arrays over an
    address (an int64), built with numba's ``carray``/``farray``."""
    from numba import types
    from numba.extending import intrinsic

    def caster(dtype):
        @intrinsic
        def cast(typingctx, addr):
            ptr = types.CPointer(dtype)

            def codegen(context, builder, signature, args):
                return builder.inttoptr(args[0], context.get_value_type(ptr))

            return ptr(types.int64), codegen

        return cast

    f64 = caster(types.float64)
    i64 = caster(types.int64)
    opts = {"cache": True, "nogil": True, "inline": "always"}

    def carray_f64(addr, size):
        return numba.carray(f64(addr), (size,))

    def carray_i64(addr, size):
        return numba.carray(i64(addr), (size,))

    def farray_f64(addr, n):
        return numba.farray(f64(addr), (6, n))

    def carray2_f64(addr, rows, stride):
        return numba.carray(f64(addr), (rows, stride))

    return {
        "_carray_f64": numba.njit(**opts)(carray_f64),
        "_carray_i64": numba.njit(**opts)(carray_i64),
        "_farray_f64": numba.njit(**opts)(farray_f64),
        "_carray2_f64": numba.njit(**opts)(carray2_f64),
    }


def fixed_addresses(ws, ip, J, pos, iwork, fwork) -> np.ndarray | None:
    """``fx`` for :func:`_fill_fixed`, or None when an array's layout is not the one it reads
    (``J`` (6, n) Fortran float64, ``pos`` (F, 3) float64 rows of whole float64 strides,
    ``ws``, ``fwork`` float64 and ``ip``, ``iwork`` int64, all C-contiguous)."""
    ok = (
        ws.dtype == np.float64 and ws.ndim == 1 and ws.flags.c_contiguous
        and fwork.dtype == np.float64 and fwork.ndim == 1 and fwork.flags.c_contiguous
        and ip.dtype == np.int64 and ip.ndim == 1 and ip.flags.c_contiguous
        and iwork.dtype == np.int64 and iwork.ndim == 1 and iwork.flags.c_contiguous
        and J.dtype == np.float64 and J.ndim == 2 and J.shape[0] == 6
        and J.flags.f_contiguous
        and pos.dtype == np.float64 and pos.ndim == 2 and pos.shape[1] == 3
        and pos.strides[1] == 8 and pos.strides[0] % 8 == 0 and pos.strides[0] >= 24
    )  # fmt: skip
    if not ok:
        return None
    fx = np.zeros(X_SIZE, dtype=np.int64)
    fx[X_WS], fx[X_WS_SIZE] = ws.ctypes.data, ws.shape[0]
    fx[X_IP], fx[X_IP_SIZE] = ip.ctypes.data, ip.shape[0]
    fx[X_J] = J.ctypes.data
    fx[X_POS], fx[X_POS_ROWS], fx[X_POS_STRIDE] = pos.ctypes.data, pos.shape[0], pos.strides[0] // 8
    fx[X_IWORK], fx[X_IWORK_SIZE] = iwork.ctypes.data, iwork.shape[0]
    fx[X_FWORK], fx[X_FWORK_SIZE] = fwork.ctypes.data, fwork.shape[0]
    return fx


def _passes(dq, C, bupper, blower, p, e, tol):
    """Kernel form of the pass-through check (after the Reduced mode's lock rows)."""
    return _row_passes(dq, C, bupper, blower, p, e, tol)


def _objective(J, w, mu, dq_law, H, f):
    """``H[:n, :n] = 2 (J_toolᵀ W² J_tool + μ I)``, ``f[:n] = −H q̇_law``; J (6, n), w (6,)."""
    _objective_views(J, w, mu, dq_law, H, f)


def _objective_views(J, w, mu, dq_law, H, f):
    """:func:`_objective`'s arithmetic (inlined into the fill kernel too)."""
    n = J.shape[1]
    for a in range(n):
        for b in range(a, n):
            s = 0.0
            for r in range(6):
                s += (J[r, a] * w[r]) * (J[r, b] * w[r])
            if a == b:
                s += mu
            s *= 2.0
            H[a, b] = s
            H[b, a] = s
    for a in range(n):
        s = 0.0
        for b in range(n):
            s += H[a, b] * dq_law[b]
        f[a] = -s


def _accept(x, dq_law, C, bupper, blower, p, e, accept_tol):
    """Clip DAQP's ``x[:n]`` into the joint box (in place) and check the rows with its slack.

    Returns:
        ``max |dq − dq_law|`` (>= 0), -1.0 when x is not finite, -2.0 when a damper row or a
        lock row is violated by more than ``accept_tol`` (the solution is inaccurate).
    """
    n = dq_law.shape[0]
    if not math.isfinite(_sumsq(x)):
        return -1.0
    xs = x[n]
    slack = 0.0 if 0.0 > xs else xs
    for i in range(n):
        v = x[i]
        lo = blower[i]
        hi = bupper[i]
        v = lo if lo > v else v
        v = hi if v > hi else v
        x[i] = v
    o = n + 1
    for i in range(p + e):
        s = 0.0
        for c in range(n):
            s += C[i, c] * x[c]
        if slack != 0.0:
            s += C[i, n] * slack
        v = s - bupper[o + i]
        if i < p:
            if v > accept_tol:
                return -2.0
        elif abs(v) > accept_tol:
            return -2.0
    worst = 0.0
    for i in range(n):
        a = abs(x[i] - dq_law[i])
        if a > worst:
            worst = a
    return worst


# --------------------------------------------------------------------------- compilation

_HELPERS = (
    "_sumsq",
    "_pair_normal",
    "_speed_radius",
    "_select",
    "_uniform_exact",
    "_joint_box",
    "_row_passes",
    "_layout",
    "_tool_jacobian",
    "_objective_views",
    "_fill_views",
    "_fill_ws",
)
_jitted: SimpleNamespace | None = None


def _general(x: np.ndarray, writable: bool) -> np.ndarray:
    """A strided (numba layout 'A') copy of ``x``, read-only unless ``writable``."""
    big = np.zeros(tuple(2 * n for n in x.shape), dtype=x.dtype)
    view = big[(slice(None, None, 2),) * x.ndim]
    view[...] = x
    view.setflags(write=writable)
    return view


def _fill_args(layout: str) -> tuple:
    """A tiny ``fill`` call: ``general`` (every input strided read-only, outputs strided),
    ``tick`` (C-contiguous writable; ``data.J`` Fortran-ordered and the frame positions a
    strided writable view, as RobotModel holds them)."""
    n, k, m, e_count, rows = 2, 2, 1, 2, 5
    size = _layout(n, e_count, rows)[-1]
    ws = np.zeros(size)
    ws[: 4 * n] = [-1.0, -1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
    ws[4 * n : 4 * n + 10] = [0.5, 0.031, 1e-9, 10.0, 0.15, 0.3, 0.3, 250.0, 1.0, 0.15]
    ws[4 * n + F_SIZE - 7 : 4 * n + F_SIZE] = [1e-3, 1.0, 1.0, 1.0, 0.5, 0.5, 0.5]
    ins = {
        "dq_law": np.zeros(n),
        "q": np.zeros(n),
        "dq_prev": np.zeros(n),
        "ip": np.array([2, e_count, rows, 1, 0, 1, 0, 1, 0, 1], dtype=np.int64),
        "J": np.zeros((6, n)),
        "pos": np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.1]]),
        "dist": np.full((k, m), 0.05),
        "t": np.zeros((k, m)),
        "r_mat": np.full((k, m), 0.15),
        "n3": np.zeros((3, k, m)),
        "seg_a": np.zeros((k, 3)),
        "seg_ab": np.zeros((k, 3)),
        "po": np.array([[0.1, 0.0, 0.0]]),
        "vel": np.zeros((m, 3)),
        "near": np.ones((k, 1), dtype=np.int64),
    }
    outs = {
        "ws": ws,
        "iwork": np.zeros(k * m + rows, dtype=np.int64),
        "fwork": np.zeros(1 + m + 2 * k * m),
    }
    if layout == "general":  # (the workspace is always the filter's own C array)
        ins = {key: _general(x, False) for key, x in ins.items()}
        outs = {key: _general(x, True) for key, x in outs.items() if key != "ws"} | {"ws": ws}
    elif layout == "tick":
        ins["J"] = np.asfortranarray(ins["J"])
        ins["pos"] = _general(ins["pos"], True)
    i, o = ins, outs
    return (
        i["dq_law"], i["q"], i["dq_prev"], 0.002, o["ws"], i["ip"], i["J"], i["pos"],
        i["dist"], i["t"], i["r_mat"], FLAG_ROWS | FLAG_CHECK | FLAG_OBJECTIVE, i["n3"], i["seg_a"],
        i["seg_ab"], i["po"], i["vel"], o["iwork"], o["fwork"], i["near"],
    )  # fmt: skip


def _warm_calls() -> list[tuple[str, tuple]]:
    """One call per kernel and array layout (general, and the tick's)."""
    calls: list[tuple[str, tuple]] = []
    for layout in ("general", "tick"):
        calls.append(("fill", _fill_args(layout)))
    args = list(_fill_args("tick"))
    pos = np.zeros((2, 12))[:, :3]
    pos[:] = args[7]
    ws, ip, J, iwork, fwork = args[4], args[5], args[6], args[17], args[18]
    fx = fixed_addresses(ws, ip, J, pos, iwork, fwork)
    keep = (ws, ip, J, pos, iwork, fwork)  # alive until the call: fx holds their addresses
    calls.append(("fill_fixed", (*args[:4], fx, *args[8:17], args[19], keep)))
    n = 2
    for general in (True, False):
        ro = (lambda x: _general(x, False)) if general else (lambda x: x)
        rw = (lambda x: _general(x, True)) if general else (lambda x: x)
        C, bu, bl = ro(np.zeros((5, n + 1))), ro(np.zeros(n + 6)), ro(np.zeros(n + 6))
        dq = ro(np.zeros(n))
        calls.append(("passes", (dq, C, bu, bl, 1, 1, 1e-9)))
        H, f = rw(np.zeros((n + 1, n + 1))), rw(np.zeros(n + 1))
        calls.append(("objective", (ro(np.zeros((6, n))), ro(np.ones(6)), 1e-3, dq, H, f)))
        calls.append(("accept", (rw(np.zeros(n + 1)), dq, C, bu, bl, 1, 1, 1e-7)))
    return calls


def jit_kernels() -> SimpleNamespace:
    """The compiled kernels (``fill``, ``fill_fixed``, ``passes``, ``objective``, ``accept``).

    The first call imports numba, compiles them (or loads them from numba's cache) for the
    layouts of :func:`_warm_calls`, runs each once and closes them to further compilation,
    so that a later call never compiles.
    """
    global _jitted
    if _jitted is None:
        import numba  # deferred: importing the controller must not import numba

        import tasks.kernels

        tasks.kernels.kernels()  # the shared helpers' callees, compiled in their own module
        space = globals()
        options = {"cache": True, "nogil": True, "error_model": "numpy"}
        space.update(_pointer_helpers(numba))
        for name in _HELPERS:
            fn = space[name]  # a shared helper may already be compiled elsewhere
            space[name] = numba.njit(**options)(getattr(fn, "py_func", fn))
        compiled = {}
        for name, args in _warm_calls():
            fn = compiled.get(name)
            if fn is None:
                fn = compiled[name] = numba.njit(**options)(space["_" + name])
            if name == "fill_fixed":
                args = args[:-1]  # the last entry keeps fx's arrays alive
            fn(*args)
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
