"""Compiled hot path of the QP laws (docs/architecture.md §6): objective, bounds, assembly.

The numpy build steps of :mod:`controller.laws.qp` (``build_pieces``, ``build_qp``,
``build_hqp_level*``) stay the reference; the kernels here compute the same quantities, with
the same formulas, in a few compiled loops that write into buffers allocated once per law
(:class:`QpWorkspace`), laid out for DAQP (``min ½xᵀHx + fᵀx, blower ≤ [I; C]x ≤ bupper``,
the first entries of the bound vectors simple bounds on x, ``sense`` 0 inequality / 5
equality). The tests hold every kernel to the numpy code (1e-12) and the laws' commands to
those of the numpy path (1e-9, closed loop).

- :func:`_objective`: EE tracking Hessian/gradient with the log-map error (pinocchio's
  ``log3``, written out), the orientation lock in Reduced mode, the DLS-like task damping
  (σ_min of ``J Jᵀ``), the regularisers and the null-space posture;
- :func:`_assemble`: the QP over ``[q̇; s]`` (``build_qp``, ``build_hqp_level1``);
- :func:`_hqp_null`: an orthonormal basis of ``null(J_stack)`` (``hqp_null_basis``, by a
  pivoted QR instead of an SVD);
- :func:`_add_repulsion`: hqp's null-space repulsion term (``Repulsion.objective``);
- :func:`_assemble_level2`, :func:`_level3`: hqp's levels 2 and 3.

The damper rows and the joint bounds reuse :mod:`tasks.kernels` (``damper_select``,
``damper_rows``, ``joint_bounds``) on the workspace's buffers.

numba is imported, and the kernels compiled (or loaded from numba's on-disk cache) with
explicit signatures (inputs any layout and read-only, outputs any layout), on the first call
of :func:`kernels`, which ``robots.kernels.warmup_all`` runs when a robot model is built: no
compilation inside a timed tick. Small products are plain loops (no BLAS inside numba); the
SVD of level 3's pinned rows (two or more redundant directions only) uses LAPACK through numba.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from robots.kernels import register_warmup

__all__ = ["N_PRM", "PRM", "kernels", "warmup"]

_EPS = float(np.finfo(float).eps)
#: pinocchio's ``TaylorSeriesExpansion::precision<2>()`` = eps^(1/3), log3's switch points.
_PREC2 = _EPS ** (1.0 / 3.0)
#: Damping of the projector's pseudo-inverse (tasks.regularization._PROJECTOR_DAMPING).
_PROJ_DAMPING = 1e-8
#: DAQP's infinity.
_INF = 1e30
#: Cyclic Jacobi sweeps at most (6×6 converges in < 10).
_JACOBI_SWEEPS = 60

#: Index of each scalar in the objective kernel's parameter vector ``prm``.
PRM = {
    "k_e": 0,
    "k_o": 1,
    "w_pos": 2,
    "w_ori": 3,
    "reduced": 4,
    "damping": 5,
    "smooth_w": 6,
    "epsilon": 7,
    "lambda_max": 8,
    "k_p": 9,
    "posture_w": 10,
}
N_PRM = len(PRM)


# --------------------------------------------------------------------------- helpers


def _log3(R, out):
    """pinocchio's ``log3`` (spatial/log.hxx, ``log3_impl``) of a 3×3 rotation into out (3,)."""
    # renormalize_rotation_matrix: columns 0, 1 normalised, 2 = c0 x c1, 0 = c1 x c2
    n0 = math.sqrt(R[0, 0] * R[0, 0] + R[1, 0] * R[1, 0] + R[2, 0] * R[2, 0])
    n1 = math.sqrt(R[0, 1] * R[0, 1] + R[1, 1] * R[1, 1] + R[2, 1] * R[2, 1])
    a0, a1, a2 = R[0, 0] / n0, R[1, 0] / n0, R[2, 0] / n0
    b0, b1, b2 = R[0, 1] / n1, R[1, 1] / n1, R[2, 1] / n1
    c0 = a1 * b2 - a2 * b1
    c1 = a2 * b0 - a0 * b2
    c2 = a0 * b1 - a1 * b0
    a0 = b1 * c2 - b2 * c1
    a1 = b2 * c0 - b0 * c2
    a2 = b0 * c1 - b1 * c0
    Rn = np.empty((3, 3))
    Rn[0, 0], Rn[1, 0], Rn[2, 0] = a0, a1, a2
    Rn[0, 1], Rn[1, 1], Rn[2, 1] = b0, b1, b2
    Rn[0, 2], Rn[1, 2], Rn[2, 2] = c0, c1, c2
    tr = Rn[0, 0] + Rn[1, 1] + Rn[2, 2]
    cos_value = (tr - 1.0) / 2.0
    prec = _PREC2
    acos_expansion = math.sqrt(2.0 * (1.0 - cos_value) + _EPS * _EPS)
    if tr <= 3.0 - prec:
        if tr >= -1.0 + prec:
            theta = math.acos(cos_value)
        else:
            theta = math.pi - acos_expansion
    else:
        theta = acos_expansion
    u0 = 0.5 * (Rn[2, 1] - Rn[1, 2])
    u1 = 0.5 * (Rn[0, 2] - Rn[2, 0])
    u2 = 0.5 * (Rn[1, 0] - Rn[0, 1])
    if cos_value >= -1.0 + prec:
        sq = u0 * u0 + u1 * u1 + u2 * u2
        if theta >= prec:
            t = theta / math.sin(theta)
        else:
            t = 1.0 + sq / 6.0 + sq * sq * 3.0 / 40.0
        out[0] = t * u0
        out[1] = t * u1
        out[2] = t * u2
        return
    # theta near pi: internal::compute_theta_axis on the largest 2 R_ii - tr + 1
    v0 = 2.0 * Rn[0, 0] - tr + 1.0
    v1 = 2.0 * Rn[1, 1] - tr + 1.0
    v2 = 2.0 * Rn[2, 2] - tr + 1.0
    if v0 >= v1:
        i0 = 0 if v0 >= v2 else 2
    else:
        i0 = 1 if v1 >= v2 else 2
    val = v0 if i0 == 0 else (v1 if i0 == 1 else v2)
    i1 = (i0 + 1) % 3
    i2 = (i0 + 2) % 3
    sign = 1.0 if Rn[i2, i1] >= Rn[i1, i2] else -1.0
    s = math.sqrt(val + _EPS + _EPS * _EPS) * sign
    axis = np.empty(3)
    axis[i0] = s / 2.0
    inv = 1.0 / (2.0 * s)
    axis[i1] = inv * (Rn[i1, i0] + Rn[i0, i1])
    axis[i2] = inv * (Rn[i2, i0] + Rn[i0, i2])
    w = inv * (Rn[i2, i1] - Rn[i1, i2])
    axis_norm = math.sqrt(axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2])
    angle = 2.0 * math.atan2(axis_norm, w)
    for k in range(3):
        out[k] = angle * (axis[k] / axis_norm)


def _rot_error(R_d, T, out):
    """``log3(R_d Rᵀ)`` with R = T[:3, :3], into out (3,)."""
    E = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            E[i, j] = R_d[i, 0] * T[j, 0] + R_d[i, 1] * T[j, 1] + R_d[i, 2] * T[j, 2]
    _log3(E, out)


def _cholesky(A, m):
    """In place: lower Cholesky factor of the (m, m) A; False when A is not positive definite."""
    for j in range(m):
        s = A[j, j]
        for k in range(j):
            s -= A[j, k] * A[j, k]
        if not s > 0.0:
            return False
        d = math.sqrt(s)
        A[j, j] = d
        for i in range(j + 1, m):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = s / d
    return True


def _jacobi_min_eig(A, m):
    """Smallest eigenvalue of the symmetric (m, m) A (cyclic Jacobi; A is overwritten)."""
    for _ in range(_JACOBI_SWEEPS):
        off = 0.0
        for p in range(m):
            for q in range(p + 1, m):
                off += A[p, q] * A[p, q]
        if off == 0.0:
            break
        for p in range(m):
            for q in range(p + 1, m):
                apq = A[p, q]
                if apq == 0.0:
                    continue
                theta = (A[q, q] - A[p, p]) / (2.0 * apq)
                t = (1.0 if theta >= 0.0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                for k in range(m):
                    akp = A[k, p]
                    akq = A[k, q]
                    A[k, p] = c * akp - s * akq
                    A[k, q] = s * akp + c * akq
                for k in range(m):
                    apk = A[p, k]
                    aqk = A[q, k]
                    A[p, k] = c * apk - s * aqk
                    A[q, k] = s * apk + c * aqk
    lowest = A[0, 0]
    for k in range(1, m):
        lowest = min(lowest, A[k, k])
    return lowest


def _task_damping_sq(J, epsilon, lambda_max):
    """qp._task_damping: λ² of DLS's variable damping from σ_min of the (m, n) J."""
    m = J.shape[0]
    n = J.shape[1]
    A = np.empty((m, m))
    for i in range(m):
        for j in range(i, m):
            s = 0.0
            for c in range(n):
                s += J[i, c] * J[j, c]
            A[i, j] = s
            A[j, i] = s
    # σ_min ≥ ε exactly when J Jᵀ − ε² I is positive definite: the usual tick (no damping)
    # costs one 6×6 Cholesky; the eigenvalue is only computed near a singularity.
    B = A.copy()
    eps_sq = epsilon * epsilon
    for i in range(m):
        B[i, i] -= eps_sq
    if _cholesky(B, m):
        return 0.0
    lowest = _jacobi_min_eig(A, m)
    sigma_min = math.sqrt(lowest) if lowest > 0.0 else 0.0
    if sigma_min >= epsilon:
        return 0.0
    ratio = sigma_min / epsilon
    return (1.0 - ratio * ratio) * lambda_max * lambda_max


# --------------------------------------------------------------------------- kernels


def _objective(J, T, p_d, R_d, v_d, w_d, q, q_post, dq_prev, prm, Ht, ct, Hr, cr, A_eq, b_eq):
    """The objective pieces of ``qp.build_pieces`` (repulsion aside) into the buffers.

    Args:
        J: (6, n) tool Jacobian; T: (4, 4) tool pose; p_d, R_d, v_d, w_d: the reference.
        q, q_post, dq_prev: (n,) joints, posture, previous command.
        prm: (N_PRM,) scalars, indexed by :data:`PRM`.
        Ht, ct: (n, n), (n,) out: tracking objective (orientation rows weighted 0 in
            Reduced mode). Hr, cr: out, regularisers + null-space posture.
        A_eq, b_eq: (3, n), (3,) out: the orientation lock (written in Reduced mode only).

    Returns:
        True when every output is finite.
    """
    m = J.shape[0]
    n = J.shape[1]
    k_e = prm[0]
    reduced = prm[4] != 0.0
    err_o = np.empty(3)
    _rot_error(R_d, T, err_o)
    x = np.empty(6)
    for i in range(3):
        x[i] = (p_d[i] - T[i, 3]) * k_e + v_d[i]
        x[3 + i] = err_o[i] * k_e + w_d[i]
    wp = prm[2] * prm[2]
    wo = 0.0 if reduced else prm[3] * prm[3]
    w2 = np.empty(6)
    for i in range(3):
        w2[i] = wp
        w2[3 + i] = wo
    for i in range(n):
        s = 0.0
        for k in range(6):
            s += J[k, i] * w2[k] * x[k]
        ct[i] = -2.0 * s
        for j in range(i, n):
            s = 0.0
            for k in range(6):
                s += J[k, i] * w2[k] * J[k, j]
            Ht[i, j] = 2.0 * s
            Ht[j, i] = 2.0 * s
    if reduced:
        k_o = prm[1]
        for i in range(3):
            b_eq[i] = err_o[i] * k_o + w_d[i]
            for c in range(n):
                A_eq[i, c] = J[3 + i, c]
    # regularisers: damping lam² = qp.damping + task damping, smoothness (posture weight 0)
    lam = math.sqrt(prm[5] + _task_damping_sq(J, prm[7], prm[8]))
    w_s = prm[6] * prm[6]
    diag = 2.0 * (w_s + lam * lam)
    for i in range(n):
        cr[i] = -2.0 * (w_s * dq_prev[i])
        for j in range(n):
            Hr[i, j] = 0.0
        Hr[i, i] = diag
    # null-space posture ‖w N (q̇ − k_p (q_post − q))‖², N = I − Jᵀ(JJᵀ + δI)⁻¹J
    if m < n:
        A = np.empty((m, m))
        for i in range(m):
            for j in range(i, m):
                s = 0.0
                for c in range(n):
                    s += J[i, c] * J[j, c]
                A[i, j] = s
                A[j, i] = s
            A[i, i] += _PROJ_DAMPING
        ok = _cholesky(A, m)
        if not ok:
            return False
        X = np.empty((m, n))  # A⁻¹ J by forward and back substitution
        for c in range(n):
            for i in range(m):
                s = J[i, c]
                for k in range(i):
                    s -= A[i, k] * X[k, c]
                X[i, c] = s / A[i, i]
            for i in range(m - 1, -1, -1):
                s = X[i, c]
                for k in range(i + 1, m):
                    s -= A[k, i] * X[k, c]
                X[i, c] = s / A[i, i]
        N = np.empty((n, n))
        for i in range(n):
            for j in range(n):
                s = 0.0
                for k in range(m):
                    s += X[k, i] * J[k, j]
                N[i, j] = (1.0 if i == j else 0.0) - s
        scale = 2.0 * prm[10] * prm[10]
        target = np.empty(n)
        for i in range(n):
            target[i] = (q_post[i] - q[i]) * prm[9]
        Hp = np.empty((n, n))
        for i in range(n):
            for j in range(i, n):
                s = 0.0
                for k in range(n):
                    s += N[k, i] * N[k, j]
                Hp[i, j] = s * scale
                Hp[j, i] = s * scale
        for i in range(n):
            s = 0.0
            for j in range(n):
                s += Hp[i, j] * target[j]
                Hr[i, j] += Hp[i, j]
            cr[i] -= s
    finite = 0.0
    for i in range(n):
        finite += ct[i] + cr[i]
        for j in range(n):
            finite += Ht[i, j] + Hr[i, j]
    return math.isfinite(finite)


def _assemble(Ha, ca, Hb, cb, G_d, h_d, lower, upper, A_eq, b_eq, n_eq, ws, wl, s_max,
              H, f, C, bupper, blower, sense):  # fmt: skip
    """The QP over ``[q̇; s]`` of ``qp._assemble`` in DAQP's layout.

    H = [[Ha + Hb, 0], [0, ws]], f = [ca + cb; wl]; simple bounds ``lower ≤ q̇ ≤ upper``,
    ``0 ≤ s ≤ s_max``; rows ``G_d q̇ − s ≤ h_d`` (all R rows of G_d, padding included), then
    ``n_eq`` equalities ``A_eq q̇ = b_eq``. Sizes: H (n+1, n+1), C (≥ R + n_eq, n+1), the bound
    vectors (≥ n+1+R+n_eq); sense is reset (every solve starts cold).

    Returns:
        0 when the data is finite and ``lower ≤ upper``, 1 for non-finite data, 2 otherwise.
    """
    n = Ha.shape[0]
    rows = G_d.shape[0]
    total = 0.0
    for i in range(n):
        for j in range(n):
            v = Ha[i, j] + Hb[i, j]
            H[i, j] = v
            total += v
        H[i, n] = 0.0
        H[n, i] = 0.0
        f[i] = ca[i] + cb[i]
        total += f[i]
    H[n, n] = ws
    f[n] = wl
    for i in range(n):
        bupper[i] = min(upper[i], _INF)
        blower[i] = max(lower[i], -_INF)
    bupper[n] = s_max
    blower[n] = 0.0
    ms = n + 1
    for r in range(rows):
        for c in range(n):
            C[r, c] = G_d[r, c]
            total += G_d[r, c]
        C[r, n] = -1.0
        bupper[ms + r] = min(h_d[r], _INF)
        blower[ms + r] = -_INF
        total += h_d[r]
    for e in range(n_eq):
        for c in range(n):
            C[rows + e, c] = A_eq[e, c]
            total += A_eq[e, c]
        C[rows + e, n] = 0.0
        bupper[ms + rows + e] = b_eq[e]
        blower[ms + rows + e] = b_eq[e]
        total += b_eq[e]
    m = ms + rows + n_eq
    for i in range(m):
        sense[i] = 5 if i >= ms + rows else 0
    if not math.isfinite(total):
        return 1
    for i in range(ms):
        if not blower[i] <= bupper[i]:
            return 2
    return 0


def _hqp_null(M, N):
    """Orthonormal basis of ``null(M)`` for M (m, n) into N[:, :r]; returns r.

    ``qp.hqp_null_basis`` takes it from an SVD; here from a Householder QR of Mᵀ with column
    pivoting (``Mᵀ P = Q R``: null(M) = range(Mᵀ)^⊥ = span Q[:, rank:]), in loops, a tenth of
    LAPACK's SVD at this size. The rank counts the |R_kk| above numpy's tolerance
    ``max(m, n) eps`` times |R_00| (the largest column norm of Mᵀ, within √m of σ_max).
    The basis spans the same space as the SVD's (its columns may differ by a rotation).
    """
    m = M.shape[0]
    n = M.shape[1]
    W = np.empty((n, m))  # Mᵀ
    for i in range(m):
        for c in range(n):
            W[c, i] = M[i, c]
    steps = min(n, m)
    V = np.zeros((n, steps))  # Householder vectors (unit), column k acting on rows k..
    used = 0
    r00 = 0.0
    rank = 0
    tol = 0.0
    for k in range(steps):
        best = -1.0
        jbest = k
        for j in range(k, m):
            sq = 0.0
            for i in range(k, n):
                sq += W[i, j] * W[i, j]
            if sq > best:
                best = sq
                jbest = j
        if jbest != k:
            for i in range(n):
                tmp = W[i, k]
                W[i, k] = W[i, jbest]
                W[i, jbest] = tmp
        norm = math.sqrt(best)
        if k == 0:
            r00 = norm
            tol = max(m, n) * _EPS * r00
        if not norm > tol:
            break
        rank += 1
        alpha = -norm if W[k, k] >= 0.0 else norm
        vsq = 0.0
        for i in range(k, n):
            v = W[i, k] - alpha if i == k else W[i, k]
            V[i, k] = v
            vsq += v * v
        vn = math.sqrt(vsq)
        if not vn > 0.0:
            continue
        for i in range(k, n):
            V[i, k] /= vn
        used = k + 1
        for j in range(k, m):
            d = 0.0
            for i in range(k, n):
                d += V[i, k] * W[i, j]
            for i in range(k, n):
                W[i, j] -= 2.0 * d * V[i, k]
    r = n - rank
    x = np.empty(n)
    for col in range(r):
        for i in range(n):
            x[i] = 0.0
        x[rank + col] = 1.0
        for k in range(used - 1, -1, -1):  # Q e = H_0 H_1 ... H_{used-1} e
            d = 0.0
            for i in range(k, n):
                d += V[i, k] * x[i]
            for i in range(k, n):
                x[i] -= 2.0 * d * V[i, k]
        for i in range(n):
            N[i, col] = x[i]
    return r


def _assemble_level2(Ht, ct, N, r, damping, pull, dq_prev, G_d, h_d, shift, lower, upper,
                     A_eq, b_eq, n_eq, H, f, C, bupper, blower, sense):  # fmt: skip
    """hqp level 2 (``build_hqp_level2``) over q̇ (n,) in DAQP's layout.

    H = Ht + 2 damping I + 2 pull N Nᵀ, f = ct − 2 pull N Nᵀ q̇_prev (N = N[:, :r]);
    simple bounds ``lower ≤ q̇ ≤ upper``; rows ``G_d q̇ ≤ h_d + shift``, then the equalities.

    Returns:
        As :func:`_assemble`.
    """
    n = Ht.shape[0]
    rows = G_d.shape[0]
    total = 0.0
    NNt = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            s = 0.0
            for k in range(r):
                s += N[i, k] * N[j, k]
            NNt[i, j] = s
    for i in range(n):
        s = 0.0
        for j in range(n):
            v = Ht[i, j]
            if i == j:
                v = v + 2.0 * damping
            if r:
                v = v + (2.0 * pull) * NNt[i, j]
            H[i, j] = v
            total += v
            s += NNt[i, j] * dq_prev[j]
        f[i] = ct[i] - (2.0 * pull) * s if r else ct[i]
        total += f[i]
        bupper[i] = min(upper[i], _INF)
        blower[i] = max(lower[i], -_INF)
    ms = n
    for row in range(rows):
        for c in range(n):
            C[row, c] = G_d[row, c]
            total += G_d[row, c]
        bupper[ms + row] = min(h_d[row] + shift, _INF)
        blower[ms + row] = -_INF
        total += h_d[row]
    for e in range(n_eq):
        for c in range(n):
            C[rows + e, c] = A_eq[e, c]
            total += A_eq[e, c]
        bupper[ms + rows + e] = b_eq[e]
        blower[ms + rows + e] = b_eq[e]
        total += b_eq[e]
    for i in range(ms + rows + n_eq):
        sense[i] = 5 if i >= ms + rows else 0
    if not math.isfinite(total):
        return 1
    for i in range(ms):
        if not blower[i] <= bupper[i]:
            return 2
    return 0


def _level3_rows(G_d, h_d, shift, dq_task, N, r, lower, upper, zero_row, G, h):
    """``qp._level3_rows`` over z (r,) into G (≥ R+2n, ≥ r), h: [G_d N; N; −N] and the
    right sides floored at 0, (numerically) zero rows written ``0 z ≤ 1``; returns the rows."""
    n = N.shape[0]
    rows = G_d.shape[0]
    for row in range(rows):
        s = h_d[row] + shift
        for c in range(n):
            s -= G_d[row, c] * dq_task[c]
        h[row] = s
        for k in range(r):
            v = 0.0
            for c in range(n):
                v += G_d[row, c] * N[c, k]
            G[row, k] = v
    for i in range(n):
        h[rows + i] = upper[i] - dq_task[i]
        h[rows + n + i] = dq_task[i] - lower[i]
        for k in range(r):
            G[rows + i, k] = N[i, k]
            G[rows + n + i, k] = -N[i, k]
    m = rows + 2 * n
    for i in range(m):
        h[i] = max(h[i], 0.0)
        sq = 0.0
        for k in range(r):
            sq += G[i, k] * G[i, k]
        if math.sqrt(sq) <= zero_row:
            for k in range(r):
                G[i, k] = 0.0
            h[i] = 1.0
    return m


def _level3(G_d, h_d, shift, dq_task, N0, r0, lower, upper, Hr, cr, zero_row, pin_tol,
            N, H_flat, f, G_flat, h):  # fmt: skip
    """hqp level 3 (``hqp_level3_basis`` + ``build_hqp_level3``) into buffers.

    N0[:, :r0]: the null basis (r0 ≥ 1). Writes the reduced basis N[:, :r] (the pinned
    directions removed), H (r, r) and f (r,) scaled to a unit largest diagonal, and the rows
    G (m, r), h[:m]; H and G C-contiguous at the start of the flat H_flat (≥ n²) and G_flat
    (≥ m n). Hr, cr: the level's objective (regularisers, + repulsion for hqp).

    Returns:
        r (0: nothing left to do; then H, f, G, h are not written).
    """
    n = N0.shape[0]
    m = G_d.shape[0] + 2 * n
    G = G_flat[: m * r0].reshape((m, r0))
    _level3_rows(G_d, h_d, shift, dq_task, N0, r0, lower, upper, zero_row, G, h)
    # tight rows with opposite unit normals pin their shared direction
    tight = np.zeros(m, dtype=np.bool_)
    norms = np.empty(m)
    count = 0
    for i in range(m):
        sq = 0.0
        for k in range(r0):
            sq += G[i, k] * G[i, k]
        norms[i] = math.sqrt(sq)
        if norms[i] > 1e-12 and h[i] <= pin_tol * norms[i]:
            tight[i] = True
            count += 1
    r = r0
    for i in range(n):
        for k in range(r0):
            N[i, k] = N0[i, k]
    if count >= 2:
        idx = np.empty(count, dtype=np.int64)
        c = 0
        for i in range(m):
            if tight[i]:
                idx[c] = i
                c += 1
        U = np.empty((count, r0))
        for a in range(count):
            for k in range(r0):
                U[a, k] = G[idx[a], k] / norms[idx[a]]
        pinned = np.zeros(count, dtype=np.bool_)
        n_pinned = 0
        for a in range(count):
            for b in range(count):
                d = 0.0
                for k in range(r0):
                    d += U[a, k] * U[b, k]
                if d <= -1.0 + 1e-9:
                    pinned[a] = True
            if pinned[a]:
                n_pinned += 1
        if n_pinned:
            P = np.empty((n_pinned, r0))
            c = 0
            for a in range(count):
                if pinned[a]:
                    for k in range(r0):
                        P[c, k] = U[a, k]
                    c += 1
            if r0 == 1:  # unit normals: the one direction is pinned
                return 0
            _, sigma, Vt = np.linalg.svd(P, full_matrices=True)
            rank = 0
            for k in range(sigma.shape[0]):
                if sigma[k] > 1e-6:
                    rank += 1
            r = r0 - rank
            for i in range(n):
                for k in range(r):
                    s = 0.0
                    for j in range(r0):
                        s += N0[i, j] * Vt[rank + k, j]
                    N[i, k] = s
            if r == 0:
                return 0
            G = G_flat[: m * r].reshape((m, r))
            _level3_rows(G_d, h_d, shift, dq_task, N, r, lower, upper, zero_row, G, h)
    H = H_flat[: r * r].reshape((r, r))
    # H = Nᵀ Hr N, f = Nᵀ (Hr q̇_task + cr), scaled to a unit largest diagonal
    HN = np.empty((n, r))
    for i in range(n):
        for k in range(r):
            s = 0.0
            for j in range(n):
                s += Hr[i, j] * N[j, k]
            HN[i, k] = s
    g = np.empty(n)
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += Hr[i, j] * dq_task[j]
        g[i] = s + cr[i]
    big = -np.inf
    for a in range(r):
        for b in range(r):
            s = 0.0
            for i in range(n):
                s += N[i, a] * HN[i, b]
            H[a, b] = s
        s = 0.0
        for i in range(n):
            s += N[i, a] * g[i]
        f[a] = s
        big = max(big, H[a, a])
    scale = 1.0 / big
    for a in range(r):
        for b in range(r):
            H[a, b] *= scale
        f[a] *= scale
    return r


def _add_repulsion(Hr, cr, J0p, normal, speed, weight, H, c):
    """H = Hr + 2 AᵀA, c = cr − 2 Aᵀb with ``A = w J0p`` (3, n), ``b = w speed n̂``: the
    objective of ``tasks.repulsion.Repulsion`` (velocity ``speed n̂``) added to Hr, cr."""
    n = Hr.shape[0]
    b0 = normal[0] * speed * weight
    b1 = normal[1] * speed * weight
    b2 = normal[2] * speed * weight
    for i in range(n):
        a0, a1, a2 = J0p[0, i] * weight, J0p[1, i] * weight, J0p[2, i] * weight
        c[i] = cr[i] + -2.0 * (a0 * b0 + a1 * b1 + a2 * b2)
        for j in range(n):
            v = a0 * (J0p[0, j] * weight) + a1 * (J0p[1, j] * weight) + a2 * (J0p[2, j] * weight)
            H[i, j] = Hr[i, j] + 2.0 * v


def _unpack_obj(obj, n):
    """Views of the objective pack: Ht (n, n), ct, Hr (n, n), cr, A_eq (3, n), b_eq (3,)."""
    nn = n * n
    o = 0
    Ht = obj[o : o + nn].reshape((n, n))
    o += nn
    ct = obj[o : o + n]
    o += n
    Hr = obj[o : o + nn].reshape((n, n))
    o += nn
    cr = obj[o : o + n]
    o += n
    A_eq = obj[o : o + 3 * n].reshape((3, n))
    o += 3 * n
    b_eq = obj[o : o + 3]
    return Ht, ct, Hr, cr, A_eq, b_eq


def _unpack_qp(qpb, n, rows):
    """Views of a DAQP pack over ``n`` variables: H (n, n), f, C (rows, n), bupper, blower
    (n + rows)."""
    o = 0
    H = qpb[o : o + n * n].reshape((n, n))
    o += n * n
    f = qpb[o : o + n]
    o += n
    C = qpb[o : o + rows * n].reshape((rows, n))
    o += rows * n
    bupper = qpb[o : o + n + rows]
    o += n + rows
    blower = qpb[o : o + n + rows]
    return H, f, C, bupper, blower


# Compiled as helpers by kernels() (an exported kernel, closed to compilation, is not called
# from another kernel).
_objective_h = _objective
_assemble_h = _assemble


def _objective_qp(J, T, p_d, R_d, v_d, w_d, q, q_post, dq_prev, prm, G_d, h_d, lower, upper,
                  obj, qpb, sense, n_eq, ws, wl, s_max):  # fmt: skip
    """:func:`_objective` then :func:`_assemble` (the qp law's QP) in one call, on the packs
    ``obj`` (:func:`_unpack_obj`) and ``qpb`` (:func:`_unpack_qp` with n+1 variables and
    R + 3 rows). Returns as :func:`_assemble`, 1 also when the objective is not finite."""
    n = J.shape[1]
    Ht, ct, Hr, cr, A_eq, b_eq = _unpack_obj(obj, n)
    ok = _objective_h(J, T, p_d, R_d, v_d, w_d, q, q_post, dq_prev, prm, Ht, ct, Hr, cr,
                      A_eq, b_eq)  # fmt: skip
    H, f, C, bupper, blower = _unpack_qp(qpb, n + 1, G_d.shape[0] + 3)
    code = _assemble_h(Ht, ct, Hr, cr, G_d, h_d, lower, upper, A_eq, b_eq, n_eq, ws, wl, s_max,
                       H, f, C, bupper, blower, sense)  # fmt: skip
    return code if ok else 1


# --------------------------------------------------------------------------- compilation

_HELPERS = ("_log3", "_rot_error", "_cholesky", "_jacobi_min_eig", "_task_damping_sq",
            "_level3_rows", "_unpack_obj", "_unpack_qp")  # fmt: skip
#: Kernels also called from other kernels, compiled as helpers too under ``<name>_h``.
_SHARED = ("_objective", "_assemble")
_compiled: SimpleNamespace | None = None


def _signatures(numba):
    t = numba.types
    f64, i64, b1 = t.float64, t.int64, t.boolean

    def ro(ndim: int):
        return t.Array(f64, ndim, "A", readonly=True)

    def rw(ndim: int, dtype=f64):
        return t.Array(dtype, ndim, "A")

    sense = rw(1, t.intc)
    return {
        "objective": b1(
            ro(2), ro(2), ro(1), ro(2), ro(1), ro(1), ro(1), ro(1), ro(1), ro(1),
            rw(2), rw(1), rw(2), rw(1), rw(2), rw(1),
        ),
        "assemble": i64(
            ro(2), ro(1), ro(2), ro(1), ro(2), ro(1), ro(1), ro(1), ro(2), ro(1), i64,
            f64, f64, f64, rw(2), rw(1), rw(2), rw(1), rw(1), sense,
        ),
        "objective_qp": i64(
            ro(2), ro(2), ro(1), ro(2), ro(1), ro(1), ro(1), ro(1), ro(1), ro(1),
            ro(2), ro(1), ro(1), ro(1), t.Array(f64, 1, "C"), t.Array(f64, 1, "C"), sense,
            i64, f64, f64, f64,
        ),
        "hqp_null": i64(ro(2), rw(2)),
        "add_repulsion": t.none(ro(2), ro(1), ro(2), ro(1), f64, f64, rw(2), rw(1)),
        "assemble_level2": i64(
            ro(2), ro(1), ro(2), i64, f64, f64, ro(1), ro(2), ro(1), f64, ro(1), ro(1),
            ro(2), ro(1), i64, rw(2), rw(1), rw(2), rw(1), rw(1), sense,
        ),
        "level3": i64(
            ro(2), ro(1), f64, ro(1), ro(2), i64, ro(1), ro(1), ro(2), ro(1), f64, f64,
            rw(2), t.Array(f64, 1, "C"), rw(1), t.Array(f64, 1, "C"), rw(1),
        ),
    }  # fmt: skip


def kernels() -> SimpleNamespace:
    """The compiled kernels, by name without the leading underscore.

    The first call imports numba and compiles every kernel for its one explicit signature
    (or loads it from numba's cache), then closes it to further compilation: any float64
    array of the right rank (any layout, read-only or not) is accepted at no extra cost.
    """
    global _compiled
    if _compiled is None:
        import numba  # deferred: importing the laws must not import numba

        space = globals()
        options = {"cache": True, "nogil": True, "error_model": "numpy"}
        for name in _HELPERS:
            space[name] = numba.njit(**options)(space[name])
        for name in _SHARED:
            space[name + "_h"] = numba.njit(**options)(space[name])
        compiled = {}
        for name, sig in _signatures(numba).items():
            fn = numba.njit(sig, **options)(space["_" + name])
            fn.disable_compile()
            compiled[name] = fn
        _compiled = SimpleNamespace(**compiled)
    return _compiled


def warmup() -> None:
    """Compile (or load from numba's cache) every kernel; idempotent, call it off the tick."""
    kernels()


register_warmup(warmup)
