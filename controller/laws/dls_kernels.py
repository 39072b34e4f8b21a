"""Compiled kernels of the DLS law's tick (numba; docs/architecture.md §5, the paper's
eqs. 19, 21, 22–23).

One call of :func:`kernels` ``.dls_command`` does the whole law on a 6 ≤ n joint arm: the tool
Jacobian from pinocchio's ``data.J``, the tool pose error (``log3``, as pinocchio computes it),
the most activated (region, obstacle) pair (speed-grown influence radius, C¹ activation) and
its control point's Jacobian, the damped least-squares inverses with variable damping and
the command of Full mode (eq. 21, or eq. 19 with the null-space projection on a redundant
arm) or Reduced mode (eqs. 22–23). Variable damping needs σ_min only below ε: a Cholesky
factorisation of ``JJᵀ − ε²I`` that succeeds proves σ_min > ε (λ² = 0, the common case);
otherwise σ_min² is the smallest eigenvalue of ``JJᵀ`` (Householder tridiagonalisation and
implicit QL for 6 rows, cyclic Jacobi for 3), and the inverse a Cholesky solve of
``JJᵀ + λ²I``. The numpy/Eigen
functions of ``controller.laws.dls``, ``tasks.ee_tracking`` and ``tasks.repulsion`` are the
references the tests hold these kernels to.

As in ``tasks.kernels``: the kernels are loaded from the ahead-of-time extension, or
compiled by numba (:func:`jit_kernels`), on the first :func:`kernels` call, never at import;
:func:`warmup` is registered with ``robots.kernels.register_warmup`` so that building a
``RobotModel`` compiles them, and no compilation happens inside a timed tick. Small products
are plain loops (no BLAS inside the kernels); every buffer is allocated once per robot
(:class:`DlsBuffers`).

Conventions: float64 arrays, C-contiguous unless said otherwise (``data.J`` and a pinocchio
rotation are Fortran-ordered views, also compiled for); outputs are written into arrays the
caller allocated.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from robots import aot as _aot
from robots.kernels import register_warmup

__all__ = [
    "GAINS",
    "MAX_ROWS",
    "OBSTACLES_DENSE",
    "OBSTACLES_GIVEN",
    "OBSTACLES_NONE",
    "REDUCED",
    "DlsBuffers",
    "kernels",
    "warmup",
    "workspace_rows",
]

#: The gains, in the order DlsBuffers stores them (``small[6]``: row 0 then row 1).
GAINS = ("k_e", "epsilon", "lambda_max", "r0_m", "t_react_s", "r_max_m", "d_crit_m", "v_rep_m_s")
#: Most rows of a damped inverse (the 6-row tool task).
MAX_ROWS = 6
#: ``obstacle_mode`` of :func:`_dls_command`: no obstacle / pick the pair from the dense
#: distance fields / the control point's Jacobian and velocity are given in the workspace.
OBSTACLES_NONE = 0
OBSTACLES_DENSE = 1
OBSTACLES_GIVEN = 2
#: Added to the obstacle mode in ``flags``: Reduced mode.
REDUCED = 4

_EPS = float(np.finfo(np.float64).eps)
# pinocchio's TaylorSeriesExpansion<double>::precision<2>() (its log3's branch threshold)
_LOG3_PREC = math.pow(_EPS, 1.0 / 3.0)
# Jacobi stops when the off-diagonal squared sum is below this times ||A||_F^2
_JACOBI_TOL = 1e-34
_JACOBI_SWEEPS = 40


# --------------------------------------------------------------------------- tool task


def _tool_jacobian(Jw, p, support, out):
    """(6, n) tool Jacobian, world axes at the tool point ``p`` (3,), rows [linear; angular].

    Column c is ``support[c] [v_c + w_c x p; w_c]`` with ``[v_c; w_c]`` column c of
    ``data.J`` (``Jw``, (6, n)): pinocchio's LOCAL_WORLD_ALIGNED frame Jacobian.
    """
    px, py, pz = p[0], p[1], p[2]
    for c in range(Jw.shape[1]):
        s = support[c]
        wx, wy, wz = Jw[3, c], Jw[4, c], Jw[5, c]
        out[0, c] = (Jw[0, c] + (wy * pz - wz * py)) * s
        out[1, c] = (Jw[1, c] + (wz * px - wx * pz)) * s
        out[2, c] = (Jw[2, c] + (wx * py - wy * px)) * s
        out[3, c] = wx * s
        out[4, c] = wy * s
        out[5, c] = wz * s


def _point_jacobian(Jw, p, support, out):
    """(3, n) linear Jacobian of a point ``p`` (3,) carried by the link ``support`` (n,)."""
    px, py, pz = p[0], p[1], p[2]
    for c in range(Jw.shape[1]):
        s = support[c]
        wx, wy, wz = Jw[3, c], Jw[4, c], Jw[5, c]
        out[0, c] = (Jw[0, c] + (wy * pz - wz * py)) * s
        out[1, c] = (Jw[1, c] + (wz * px - wx * pz)) * s
        out[2, c] = (Jw[2, c] + (wx * py - wy * px)) * s


def _theta_axis(i0, val, R):
    """pinocchio's ``internal::compute_theta_axis<i0>``: (angle, axis) near θ = π."""
    i1 = (i0 + 1) % 3
    i2 = (i0 + 2) % 3
    sign = 1.0 if R[i2, i1] >= R[i1, i2] else -1.0
    s = math.sqrt(val + _EPS + _EPS * _EPS) * sign
    a0 = s / 2.0
    inv = 1.0 / (2.0 * s)
    a1 = inv * (R[i1, i0] + R[i0, i1])
    a2 = inv * (R[i2, i0] + R[i0, i2])
    w = inv * (R[i2, i1] - R[i1, i2])
    norm = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    angle = 2.0 * math.atan2(norm, w)
    # axis components in the order (i0, i1, i2)
    return angle, a0 / norm, a1 / norm, a2 / norm


def _log3(M, R, out):
    """``out`` (3,) = pinocchio's ``log3(M)`` for a (3, 3) rotation ``M``; ``R`` (3, 3) scratch.

    The same branches and formulas as pinocchio's ``log3_impl`` (renormalised matrix, acos
    or its expansions near 0 and π, the axis-from-diagonal branch at θ ≈ π).
    """
    # renormalize_rotation_matrix: columns 0, 1 normalised, 2 = 0 x 1, 0 = 1 x 2
    n0 = math.sqrt(M[0, 0] * M[0, 0] + M[1, 0] * M[1, 0] + M[2, 0] * M[2, 0])
    n1 = math.sqrt(M[0, 1] * M[0, 1] + M[1, 1] * M[1, 1] + M[2, 1] * M[2, 1])
    for i in range(3):
        R[i, 0] = M[i, 0] / n0
        R[i, 1] = M[i, 1] / n1
    R[0, 2] = R[1, 0] * R[2, 1] - R[2, 0] * R[1, 1]
    R[1, 2] = R[2, 0] * R[0, 1] - R[0, 0] * R[2, 1]
    R[2, 2] = R[0, 0] * R[1, 1] - R[1, 0] * R[0, 1]
    R[0, 0] = R[1, 1] * R[2, 2] - R[2, 1] * R[1, 2]
    R[1, 0] = R[2, 1] * R[0, 2] - R[0, 1] * R[2, 2]
    R[2, 0] = R[0, 1] * R[1, 2] - R[1, 1] * R[0, 2]
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    cos_value = (tr - 1.0) / 2.0
    prec = _LOG3_PREC
    if cos_value >= -1.0 + prec:
        acos_expansion = math.sqrt(2.0 * (1.0 - cos_value) + _EPS * _EPS)
        if tr <= 3.0 - prec:
            theta = math.acos(cos_value) if tr >= -1.0 + prec else math.pi - acos_expansion
        else:
            theta = acos_expansion
        u0 = 0.5 * (R[2, 1] - R[1, 2])
        u1 = 0.5 * (R[0, 2] - R[2, 0])
        u2 = 0.5 * (R[1, 0] - R[0, 1])
        if theta >= prec:
            t = theta / math.sin(theta)
        else:
            sq = u0 * u0 + u1 * u1 + u2 * u2
            t = 1.0 + sq / 6.0 + sq * sq * 3.0 / 40.0
        out[0] = t * u0
        out[1] = t * u1
        out[2] = t * u2
        return
    v0 = 2.0 * R[0, 0] - tr + 1.0
    v1 = 2.0 * R[1, 1] - tr + 1.0
    v2 = 2.0 * R[2, 2] - tr + 1.0
    if v0 >= v1:
        i0, val = (0, v0) if v0 >= v2 else (2, v2)
    else:
        i0, val = (1, v1) if v1 >= v2 else (2, v2)
    angle, b0, b1, b2 = _theta_axis(i0, val, R)
    out[i0] = angle * b0
    out[(i0 + 1) % 3] = angle * b1
    out[(i0 + 2) % 3] = angle * b2


def _pose_error(p, R, p_d, R_d, scratch, out):
    """``out`` (6,) = ``[p_d − p; log3(R_d Rᵀ)]`` (tasks.ee_tracking.pose_error).

    scratch: (2, 3, 3).
    """
    M = scratch[0]
    for i in range(3):
        out[i] = p_d[i] - p[i]
        for j in range(3):
            M[i, j] = R_d[i, 0] * R[j, 0] + R_d[i, 1] * R[j, 1] + R_d[i, 2] * R[j, 2]
    _log3(M, scratch[1], out[3:])


# --------------------------------------------------------------------------- DLS inverse


def _gram(J, A):
    """``A = J Jᵀ`` (m, m) of a (m, n) ``J``."""
    m = J.shape[0]
    n = J.shape[1]
    for i in range(m):
        for j in range(i + 1):
            s = 0.0
            for c in range(n):
                s += J[i, c] * J[j, c]
            A[i, j] = s
            A[j, i] = s


def _min_eigenvalue_jacobi(A, W):
    """Smallest eigenvalue of the symmetric (m, m) ``A`` by cyclic Jacobi (``W`` (m, m) scratch).

    Rotations as Golub & Van Loan's symmetric Schur decomposition; an off-diagonal entry
    negligible beside both its diagonal entries is zeroed; stops when the off-diagonal mass
    is below ``1e-34 ||A||_F²`` (eigenvalues then within ~1e-17 ||A|| of converged).
    """
    m = A.shape[0]
    fro = 0.0
    for i in range(m):
        for j in range(m):
            W[i, j] = A[i, j]
            fro += A[i, j] * A[i, j]
    for sweep in range(_JACOBI_SWEEPS):
        off = 0.0
        for i in range(m):
            for j in range(i):
                off += W[i, j] * W[i, j]
        if off <= _JACOBI_TOL * fro:
            break
        for p in range(m - 1):
            for q in range(p + 1, m):
                apq = W[p, q]
                if apq == 0.0:
                    continue
                app = W[p, p]
                aqq = W[q, q]
                g = 100.0 * abs(apq)
                if sweep > 3 and abs(app) + g == abs(app) and abs(aqq) + g == abs(aqq):
                    W[p, q] = 0.0
                    W[q, p] = 0.0
                    continue
                theta = (aqq - app) / (2.0 * apq)
                if abs(theta) > 1e150:
                    t = 0.5 / theta
                else:
                    t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
                    if theta < 0.0:
                        t = -t
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                W[p, p] = app - t * apq
                W[q, q] = aqq + t * apq
                W[p, q] = 0.0
                W[q, p] = 0.0
                for r in range(m):
                    if r != p and r != q:
                        wrp = W[r, p]
                        wrq = W[r, q]
                        W[r, p] = c * wrp - s * wrq
                        W[p, r] = W[r, p]
                        W[r, q] = s * wrp + c * wrq
                        W[q, r] = W[r, q]
    lowest = W[0, 0]
    for i in range(1, m):
        lowest = min(lowest, W[i, i])
    return lowest


def _min_eigenvalue_tridiagonal(A, W, d, e):
    """Smallest eigenvalue of the symmetric (m, m) ``A``: Householder reduction to
    tridiagonal form, then implicit QL with Wilkinson shifts (Numerical Recipes' ``tred2``
    and ``tqli`` without eigenvectors; Eigen's SelfAdjointEigenSolver takes the same two
    steps). W: (m, m) scratch; d, e: (>= m,) scratch. NaN when QL does not converge.
    """
    m = A.shape[0]
    for i in range(m):
        for j in range(m):
            W[i, j] = A[i, j]
    for i in range(m - 1, 0, -1):
        l = i - 1  # noqa: E741 - the reference's name
        h = 0.0
        scale = 0.0
        if l > 0:
            for k in range(l + 1):
                scale += abs(W[i, k])
            if scale == 0.0:
                e[i] = W[i, l]
            else:
                for k in range(l + 1):
                    W[i, k] /= scale
                    h += W[i, k] * W[i, k]
                f = W[i, l]
                g = -math.sqrt(h) if f >= 0.0 else math.sqrt(h)
                e[i] = scale * g
                h -= f * g
                W[i, l] = f - g
                f = 0.0
                for j in range(l + 1):
                    g = 0.0
                    for k in range(j + 1):
                        g += W[j, k] * W[i, k]
                    for k in range(j + 1, l + 1):
                        g += W[k, j] * W[i, k]
                    e[j] = g / h
                    f += e[j] * W[i, j]
                hh = f / (h + h)
                for j in range(l + 1):
                    f = W[i, j]
                    g = e[j] - hh * f
                    e[j] = g
                    for k in range(j + 1):
                        W[j, k] -= f * e[k] + g * W[i, k]
        else:
            e[i] = W[i, l]
    for i in range(m):
        d[i] = W[i, i]
    # QL on the tridiagonal matrix: diagonal d, sub-diagonal e[1:]
    for i in range(1, m):
        e[i - 1] = e[i]
    e[m - 1] = 0.0
    for l in range(m):  # noqa: E741
        for _ in range(60):
            mm = l
            while mm < m - 1:
                dd = abs(d[mm]) + abs(d[mm + 1])
                if abs(e[mm]) + dd == dd:
                    break
                mm += 1
            if mm == l:
                break
            g = (d[l + 1] - d[l]) / (2.0 * e[l])
            r = math.sqrt(g * g + 1.0) if abs(g) < 1e150 else abs(g)  # hypot(g, 1), cheaper
            g = d[mm] - d[l] + e[l] / (g + (r if g >= 0.0 else -r))
            s = 1.0
            c = 1.0
            p = 0.0
            i = mm - 1
            deflated = False
            while i >= l:
                f = s * e[i]
                b = c * e[i]
                r = math.sqrt(f * f + g * g)  # hypot: entries are far from overflow
                e[i + 1] = r
                if r == 0.0:
                    d[i + 1] -= p
                    e[mm] = 0.0
                    deflated = True
                    break
                s = f / r
                c = g / r
                g = d[i + 1] - p
                r = (d[i] - g) * s + 2.0 * c * b
                p = s * r
                d[i + 1] = g + p
                g = c * r - b
                i -= 1
            if deflated:
                continue
            d[l] -= p
            e[l] = g
            e[mm] = 0.0
        else:
            return math.nan
    lowest = d[0]
    for i in range(1, m):
        lowest = min(lowest, d[i])
    return lowest


def _min_eigenvalue(A, W, d, e):
    """Smallest eigenvalue of the symmetric (m, m) ``A``: tridiagonal QL from 5 rows up
    (Jacobi if it does not converge), cyclic Jacobi below. W: (m, m); d, e: (>= m,)."""
    if A.shape[0] >= 5:
        lowest = _min_eigenvalue_tridiagonal(A, W, d, e)
        if lowest == lowest:
            return lowest
    return _min_eigenvalue_jacobi(A, W)


def _variable_damping(sigma_min, epsilon, lambda_max):
    """λ² of controller.laws.dls.variable_damping."""
    if sigma_min >= epsilon:
        return 0.0
    ratio = sigma_min / epsilon
    return (1.0 - ratio * ratio) * lambda_max * lambda_max


def _cholesky(A, shift, L):
    """Lower Cholesky factor ``L`` of ``A − shift I`` (m, m); False (L partly NaN) when that
    matrix is not positive definite (a pivot <= 0)."""
    m = A.shape[0]
    ok = True
    for j in range(m):
        s = A[j, j] - shift
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            ok = False
        d = math.sqrt(s) if s > 0.0 else math.nan
        L[j, j] = d
        for i in range(j + 1, m):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / d
        for i in range(j):
            L[i, j] = 0.0
    return ok


def _cholesky_solve_columns(L, B, out):
    """``out`` (m, n) = ``(L Lᵀ)⁻¹ B`` for a (m, n) ``B``: forward then back substitution
    on every column of B, the columns interleaved, each pivot's division done once as a
    reciprocal (within an ulp of dividing)."""
    m = B.shape[0]
    n = B.shape[1]
    for i in range(m):
        inv = 1.0 / L[i, i]
        for c in range(n):
            s = B[i, c]
            for k in range(i):
                s -= L[i, k] * out[k, c]
            out[i, c] = s * inv
    for i in range(m - 1, -1, -1):
        inv = 1.0 / L[i, i]
        for c in range(n):
            s = out[i, c]
            for k in range(i + 1, m):
                s -= L[k, i] * out[k, c]
            out[i, c] = s * inv


def _damped_inverse(J, epsilon, lambda_max, A, W, V, out, need_sigma):
    """``out`` (m, n) = ``J*ᵀ``, ``J* = Jᵀ(JJᵀ + λ²I)⁻¹``, of a (m, n) J, m ≤ n (the inverse
    transposed: rows of n, like J); returns (λ², σ_min).

    controller.laws.dls.damped_inverse: σ_min from the smallest eigenvalue of ``JJᵀ``,
    λ² from the variable damping, the inverse by a Cholesky solve. Unless ``need_sigma``,
    a Cholesky factorisation of ``JJᵀ − ε²I`` first: when it succeeds σ_min > ε, so λ² = 0
    and the eigen-solver is skipped (σ_min is then returned as NaN). A, W: (m, m) scratch
    (A holds the factor after the call); V: (2, >= m) scratch.
    """
    m = J.shape[0]
    _gram(J, A)
    if not need_sigma and _cholesky(A, epsilon * epsilon, W):
        lambda_sq = 0.0
        sigma_min = math.nan
    else:
        lowest = _min_eigenvalue(A, W, V[0], V[1])
        sigma_min = math.sqrt(lowest) if lowest > 0.0 else 0.0
        lambda_sq = _variable_damping(sigma_min, epsilon, lambda_max)
    _cholesky(A, -lambda_sq, W)
    for i in range(m):
        for j in range(m):
            A[i, j] = W[i, j]
    _cholesky_solve_columns(A, J, out)
    return lambda_sq, sigma_min


# --------------------------------------------------------------------------- repulsion


def _repulsion_pick(dist, n3, vel, r0, t_react, r_max, d_crit):
    """The most activated pair (tasks.repulsion.closest_repulsion's rule) on dense fields.

    r_eff as ``tasks.kernels._radius_dense``, the pick as ``tasks.kernels._pick``.
    dist: (K, M); n3: (3, K, M) normals; vel: (M, 3).

    Returns:
        (flat index, s, r_eff of the pair); ``s = inf`` when no pair is active.
    """
    m_count = dist.shape[1]
    best = 0
    s_best = np.inf
    r_best = r0
    best_d = np.inf
    best_d_at = 0
    for k in range(dist.shape[0]):
        for j in range(m_count):
            d = dist[k, j]
            if d < best_d:
                best_d = d
                best_d_at = k * m_count + j
            v = n3[0, k, j] * vel[j, 0] + n3[1, k, j] * vel[j, 1] + n3[2, k, j] * vel[j, 2]
            r = min(max(v, 0.0) * t_react + r0, r_max)
            if d < r:
                s = (d - d_crit) / (r - d_crit)
                if s < s_best:
                    s_best = s
                    best = k * m_count + j
                    r_best = r
    if s_best <= 0.0 and best_d_at != best:
        best = best_d_at
        k = best // m_count
        j = best % m_count
        v = n3[0, k, j] * vel[j, 0] + n3[1, k, j] * vel[j, 1] + n3[2, k, j] * vel[j, 2]
        r_best = min(max(v, 0.0) * t_react + r0, r_max)
    return best, s_best, r_best


def _activation(s):
    """C¹ activation of ``s = (d − d_crit)/(r_eff − d_crit) < 1``: 1 at s ≤ 0, raised cosine."""
    return 1.0 if s <= 0.0 else 0.5 * (1.0 + math.cos(math.pi * s))


# --------------------------------------------------------------------------- the law


# The law's buffers (DlsBuffers): ``rows``, a (R, n) array of n-wide rows, holds the joint
# supports (K + 1 rows) then the blocks of _dls_command; ``small`` (8, 6, 6) the 6-wide
# scratch, its last two matrices the header: gains (row 0 and row 1) and diagnostics.
_BLOCK_ROWS = 6 + 6 + 3 + 3 + 3 + 6 + 6 + 1  # J, J*ᵀ, J_0p, J_0p N*, (J_0p N*)*ᵀ, J_R, J_R*ᵀ, dq


def workspace_rows(n: int, k: int) -> int:
    """Rows of the (R, n) workspace of :func:`_dls_command` for n joints and k regions:
    the supports, the blocks and N* (n rows)."""
    return k + 1 + _BLOCK_ROWS + n


def _j0p_row(k: int) -> int:
    """First row of the (3, n) J_0p block."""
    return k + 1 + 12


def _dls_command(Jw, p_tool, R_tool, p_d, R_d, v_d, w_d, dist, n3, p3, vel, flags, rows, small, dq):
    """The DLS law's command of one tick (controller.laws.dls.DlsLaw.compute), n ≥ 6.

    Args:
        Jw: (6, n) ``data.J``. p_tool: (3,), R_tool: (3, 3) tool pose, world.
        p_d, R_d, v_d, w_d: the reference sample ((3,), (3, 3), (3,), (3,)).
        dist: (K, M) distances; n3, p3: (3, K, M) normals and closest points; vel: (M, 3).
        flags: ``obstacle_mode + REDUCED * reduced``: :data:`OBSTACLES_NONE`,
            :data:`OBSTACLES_DENSE` or :data:`OBSTACLES_GIVEN` (the J_0p rows and x_0
            hold the control point's Jacobian and repulsive velocity); reduced = Reduced
            mode (eqs. 22–23), else Full (eq. 21; eq. 19 when n > 6).
        rows, small: the buffers of a :class:`DlsBuffers` (supports and gains filled in;
            the diagnostics written back: λ² of the tool inverse, region, obstacle,
            activation, distance).
        dq: (n,) out, rad/s.

    Returns:
        1 when a control point repels, 0 when not (``dq = J* x_c``), -1 when an input has
        the wrong shape (nothing computed).
    """
    obstacle_mode = flags & 3
    reduced = flags >= REDUCED
    n = Jw.shape[1]
    header = small[6]
    k_count = int(header[1, 2])
    m_count = dist.shape[1]
    if p_d.shape[0] != 3 or v_d.shape[0] != 3 or w_d.shape[0] != 3:
        return -1
    if R_d.shape[0] != 3 or R_d.shape[1] != 3 or dq.shape[0] != n:
        return -1
    if obstacle_mode == OBSTACLES_DENSE:
        if dist.shape[0] != k_count or vel.shape[0] != m_count or vel.shape[1] != 3:
            return -1
        for field in (n3, p3):
            if field.shape[0] != 3 or field.shape[1] != k_count or field.shape[2] != m_count:
                return -1
    k_e, epsilon, lambda_max = header[0, 0], header[0, 1], header[0, 2]
    info = small[7, 0]
    o = k_count + 1  # rows[:o]: the supports
    J = rows[o : o + 6]
    J_star_t = rows[o + 6 : o + 12]
    dq_task = rows[o + _BLOCK_ROWS - 1]
    A = small[0]
    W = small[1]
    vectors = small[2]  # rows: e, x_c, x_0 (DlsBuffers.x0), the point P_r, eq. 19's residual
    # tool task: J, e, x_c = [v_d; w_d] + k_e e (tasks.ee_tracking)
    _tool_jacobian(Jw, p_tool, rows[0], J)
    _pose_error(p_tool, R_tool, p_d, R_d, small[4:6, :3, :3], vectors[0])
    for i in range(6):
        vectors[1, i] = vectors[0, i] * k_e
    for i in range(3):
        vectors[1, i] += v_d[i]
        vectors[1, 3 + i] += w_d[i]
    lambda_sq, _ = _damped_inverse(J, epsilon, lambda_max, A, W, small[3], J_star_t, False)
    info[0] = lambda_sq
    x_c = vectors[1]
    for c in range(n):
        s = 0.0
        for r in range(6):
            s += J_star_t[r, c] * x_c[r]
        dq_task[c] = s
        dq[c] = s
    if obstacle_mode == OBSTACLES_NONE:
        return 0
    J0p = rows[o + 12 : o + 15]
    x_0 = vectors[2]
    if obstacle_mode == OBSTACLES_DENSE:
        if k_count * m_count == 0:
            return 0
        best, s, _ = _repulsion_pick(
            dist, n3, vel, header[0, 3], header[0, 4], header[0, 5], header[1, 0]
        )
        if s >= 1.0:
            return 0
        a_v = _activation(s)
        if a_v <= 0.0:
            return 0
        k = best // m_count
        j = best % m_count
        gain = a_v * header[1, 1]
        point = vectors[3]
        for i in range(3):
            x_0[i] = n3[i, k, j] * gain
            point[i] = p3[i, k, j]
        _point_jacobian(Jw, point, rows[1 + k], J0p)
        info[1] = k
        info[2] = j
        info[3] = a_v
        info[4] = dist[k, j]
    # OBSTACLES_GIVEN: J_0p and x_0 were filled by the caller
    if reduced:
        # eqs. 22–23: J_R = [J_0p; J_o], q̇ = J* x_c + J_R* [ẋ_0; 0]
        JR = rows[o + 21 : o + 27]
        JR_star_t = rows[o + 27 : o + 33]
        for i in range(3):
            for c in range(n):
                JR[i, c] = J0p[i, c]
                JR[3 + i, c] = J[3 + i, c]
        _damped_inverse(JR, epsilon, lambda_max, A, W, small[3], JR_star_t, False)
        for c in range(n):
            s = 0.0
            for r in range(3):
                s += JR_star_t[r, c] * x_0[r]
            dq[c] = dq_task[c] + s
        return 1
    # 3 x 3 Gram matrix and scratch: the top-left corners of A and W
    A3 = A[:3, :3]
    W3 = W[:3, :3]
    JN_star_t = rows[o + 18 : o + 21]
    if n > 6:
        # eq. 19: q̇ = J* x_c + (J_0p N*)* (ẋ_0 − J_0p J* x_c), N* = I − J* J
        N = rows[o + _BLOCK_ROWS : o + _BLOCK_ROWS + n]
        JN = rows[o + 15 : o + 18]
        for i in range(n):
            for c in range(n):
                s = 0.0
                for r in range(6):
                    s += J_star_t[r, i] * J[r, c]
                N[i, c] = (1.0 if i == c else 0.0) - s
        for r in range(3):
            for c in range(n):
                s = 0.0
                for i in range(n):
                    s += J0p[r, i] * N[i, c]
                JN[r, c] = s
        _damped_inverse(JN, epsilon, lambda_max, A3, W3, small[3], JN_star_t, False)
        resid = vectors[4]
        for r in range(3):
            s = 0.0
            for c in range(n):
                s += J0p[r, c] * dq_task[c]
            resid[r] = x_0[r] - s
        for c in range(n):
            s = 0.0
            for r in range(3):
                s += JN_star_t[r, c] * resid[r]
            dq[c] = dq_task[c] + s
    else:
        # eq. 21: q̇ = J* x_c + J_0p* ẋ_0
        _damped_inverse(J0p, epsilon, lambda_max, A3, W3, small[3], JN_star_t, False)
        for c in range(n):
            s = 0.0
            for r in range(3):
                s += JN_star_t[r, c] * x_0[r]
            dq[c] = dq_task[c] + s
    return 1


# --------------------------------------------------------------------------- buffers


def _support_rows(model, frame_ids) -> np.ndarray:
    """(len(frame_ids), nv): 1 where joint column c moves the frame (its joint's supports)."""
    out = np.zeros((len(frame_ids), model.nv))
    for row, fid in enumerate(frame_ids):
        for joint in model.supports[model.frames[fid].parentJoint]:
            if joint > 0:
                out[row, model.idx_vs[joint]] = 1.0
    return out


class DlsBuffers:
    """The arrays :func:`_dls_command` works in, allocated once per robot.

    Attributes:
        n, k: Joints and regions.
        Jw: (6, n) the live ``data.J`` view (world joint axes, refreshed by each update).
        p_tool, R_tool: (3,), (3, 3) live views of the tool placement.
        rows: (R, n) workspace; its first K + 1 rows ``support``: the joint support of the
            tool (row 0) and of each region's link (1 = the joint moves it); ``j0p`` (3, n)
            the control point's Jacobian when it is given.
        small: (8, 6, 6) scratch; ``x0`` (3,) the control point's repulsive velocity when
            it is given; ``info`` (5,) the diagnostics out; the gains in ``small[6]``
            (:meth:`set_gains`).
        no_dist, no_field, no_vel: empty (0, 0), (3, 0, 0), (0, 3) stand-ins when there is
            no obstacle.
    """

    def __init__(self, robot) -> None:
        """Buffers for ``robot`` (a ``robots.RobotModel``; read through its public API)."""
        model, data = robot.model, robot.data
        n, k = robot.nq, len(robot.region_names)
        self.n, self.k = n, k
        self.Jw = data.J
        tool = data.oMf[model.getFrameId(robot.tool_frame)]
        self.p_tool = tool.translation
        self.R_tool = tool.rotation
        frames = [model.getFrameId(robot.tool_frame)]
        frames += [model.getFrameId(name) for name in robot.region_frames]
        self.rows = np.zeros((workspace_rows(n, k), n))
        self.support = self.rows[: k + 1]
        self.support[...] = _support_rows(model, frames)
        self.j0p = self.rows[_j0p_row(k) : _j0p_row(k) + 3]
        self.small = np.zeros((8, MAX_ROWS, MAX_ROWS))
        self.small[6, 1, 2] = k
        self.x0 = self.small[2, 2, :3]
        self.info = self.small[7, 0, :5]
        self.no_dist = np.zeros((0, 0))
        self.no_field = np.zeros((3, 0, 0))
        self.no_vel = np.zeros((0, 3))

    def set_gains(self, k_e: float, dls, repulsion) -> None:
        """Write the gains (:data:`GAINS`) from ``k_e`` (1/s), DlsParams, RepulsionParams."""
        header = self.small[6]
        header[0, :6] = (
            k_e,
            dls.epsilon,
            dls.lambda_max,
            repulsion.r0_m,
            repulsion.t_react_s,
            repulsion.r_max_m,
        )
        header[1, :2] = (repulsion.d_crit_m, repulsion.v_rep_m_s)


# --------------------------------------------------------------------------- compilation

_FUNCTIONS = (
    "_tool_jacobian",
    "_point_jacobian",
    "_theta_axis",
    "_log3",
    "_pose_error",
    "_gram",
    "_min_eigenvalue_jacobi",
    "_min_eigenvalue_tridiagonal",
    "_min_eigenvalue",
    "_variable_damping",
    "_cholesky",
    "_cholesky_solve_columns",
    "_damped_inverse",
    "_repulsion_pick",
    "_activation",
    "_dls_command",
)
#: The kernels :func:`kernels` exposes (the rest are helpers of these).
_KERNELS = (
    "tool_jacobian",
    "point_jacobian",
    "pose_error",
    "log3",
    "min_eigenvalue",
    "min_eigenvalue_jacobi",
    "damped_inverse",
    "repulsion_pick",
    "dls_command",
)
_jitted: SimpleNamespace | None = None


def _general(x: np.ndarray, writable: bool) -> np.ndarray:
    """A strided (numba layout 'A') copy of ``x``, read-only unless ``writable``: compiled
    for it, a kernel accepts any float64 array of that rank without compiling again."""
    big = np.zeros(tuple(2 * n for n in x.shape), dtype=x.dtype)
    view = big[(slice(None, None, 2),) * x.ndim]
    view[...] = x
    view.setflags(write=writable)
    return view


def _warm_calls() -> list[tuple[str, tuple]]:
    """Calls of every kernel on tiny inputs: general layouts (read-only inputs), then the
    tick's exact types (``data.J`` and the tool rotation Fortran-ordered, the rest C)."""
    n = 7
    rng = np.random.default_rng(0)
    Jw = rng.standard_normal((6, n))
    eye = np.eye(3)
    p3, v3 = np.zeros(3), np.zeros(3)
    dist = np.full((2, 1), 0.05)
    n3 = np.zeros((3, 2, 1))
    n3[2] = 1.0
    vel = np.zeros((1, 3))
    gains = np.array([1.0, 0.04, 0.04, 0.15, 0.3, 0.3, 0.06, 0.6])
    support = np.ones(n)
    A, W = np.zeros((6, 6)), np.zeros((6, 6))
    calls: list[tuple[str, tuple]] = []
    for general in (True, False):
        ro = (lambda x: _general(x, False)) if general else np.array
        rw = (lambda x: _general(x, True)) if general else np.array
        fortran = ro if general else np.asfortranarray
        calls += [
            ("tool_jacobian", (fortran(Jw), ro(p3), ro(support), rw(np.zeros((6, n))))),
            ("point_jacobian", (fortran(Jw), ro(p3), ro(support), rw(np.zeros((3, n))))),
            ("pose_error", (ro(p3), fortran(eye), ro(p3), ro(eye), rw(np.zeros((2, 3, 3))),
                            rw(np.zeros(6)))),
            ("log3", (ro(eye), rw(np.zeros((3, 3))), rw(np.zeros(3)))),
            ("min_eigenvalue", (ro(A + np.eye(6)), rw(W), rw(np.zeros(6)), rw(np.zeros(6)))),
            ("min_eigenvalue_jacobi", (ro(A + np.eye(6)), rw(W))),
            ("damped_inverse", (ro(Jw), 0.04, 0.04, rw(A), rw(W), rw(np.zeros((2, 6))),
                                rw(np.zeros((6, n))), True)),
            ("damped_inverse", (ro(Jw), 0.04, 0.04, rw(A), rw(W), rw(np.zeros((2, 6))),
                                rw(np.zeros((6, n))), False)),
            ("repulsion_pick", (ro(dist), ro(n3), ro(vel), 0.15, 0.3, 0.3, 0.06)),
        ]  # fmt: skip
        for mode in (OBSTACLES_NONE, OBSTACLES_DENSE, OBSTACLES_GIVEN):
            for reduced in (False, True):
                # the buffers and dq are always the law's own C arrays
                rows = np.ones((workspace_rows(n, 2), n))
                small = np.zeros((8, MAX_ROWS, MAX_ROWS))
                small[6, 0, :6] = gains[:6]
                small[6, 1, :3] = (gains[6], gains[7], 2)
                args = (
                    fortran(Jw), ro(p3), fortran(eye), ro(p3), ro(eye), ro(v3), ro(v3),
                    ro(dist), ro(n3), ro(n3), ro(vel), mode + REDUCED * reduced, rows, small,
                    np.zeros(n),
                )  # fmt: skip
                calls.append(("dls_command", args))
    return calls


def jit_kernels() -> SimpleNamespace:
    """The compiled kernels, by name without the leading underscore (:data:`_KERNELS`).

    The first call imports numba, compiles every kernel (or loads it from numba's cache)
    for general array types and for the tick's exact types, runs each once and closes it
    to further compilation, so that a later call never compiles.
    """
    global _jitted
    if _jitted is None:
        import numba  # deferred: importing the law must not import numba

        space = globals()
        # the GIL kept: releasing and taking it back costs more than these µs-long kernels
        options = {"cache": True, "nogil": False, "error_model": "numpy"}
        # Every function compiled first: the kernels call each other through the globals.
        for name in _FUNCTIONS:
            space[name] = numba.njit(**options)(space[name])
        # The kernels called from Python are dispatchers of their own, holding only the
        # signatures of the warm-up calls: the helpers' copies also gather the signatures
        # their callers compile, which could make a later call's match ambiguous.
        public = {name: numba.njit(**options)(space["_" + name].py_func) for name in _KERNELS}
        public["dls_command"] = space["_dls_command"]  # only ever called from Python
        for name, args in _warm_calls():
            public[name](*args)
        for fn in public.values():
            fn.disable_compile()
        _jitted = SimpleNamespace(**public)
    return _jitted


def kernels() -> SimpleNamespace:
    """The kernels, from the ahead-of-time extension or else :func:`jit_kernels`."""
    return _aot.kernels_of(__name__, jit_kernels)


def warmup() -> None:
    """Load (ahead of time) or compile every kernel; idempotent, call it off the tick."""
    kernels()


register_warmup(warmup)
