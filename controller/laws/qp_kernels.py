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
- :func:`_assemble_level2`, :func:`_level3`: hqp's levels 2 and 3;
- the fused tick (what the laws run with DAQP): :func:`_prepare` (bounds, radii, damper rows
  with their point Jacobians, hqp's null repulsion, objective and the first QP in one call),
  :func:`_level2_fused`, :func:`_level3_fused` (a one-dimensional level 3 solved in place)
  and :func:`_command`, on the workspaces laid out by :func:`layout`.

The damper rows and the joint bounds reuse :mod:`tasks.kernels` (``damper_select``,
``damper_rows``, ``joint_bounds``) on the workspace's buffers.

The kernels are loaded from the ahead-of-time extension (``robots.aot``), or numba compiles
them (or loads them from its on-disk cache, :func:`jit_kernels`) with explicit signatures
(inputs any layout and read-only, outputs any layout), on the first call of :func:`kernels`,
which ``robots.kernels.warmup_all`` runs when a robot model is built: no compilation inside
a timed tick. Small products are plain loops (no BLAS inside numba); the SVD of level 3's
pinned rows (two or more redundant directions only) uses LAPACK through numba.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from robots import aot as _aot
from robots.kernels import register_warmup

# A shared helper, compiled in here too (it calls tasks.kernels' compiled _unit_normal
# through that module's globals: kernels() below has it compile first).
from tasks.kernels import CLOUD_BLOCK, _pair_normal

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


# --------------------------------------------------------------------------- fused tick
#
# One call per law tick instead of a dozen (numba's dispatch costs per call and per argument):
# the joint bounds, the influence radii, the damper selection, the pairs' normals and point
# Jacobians, the damper rows, hqp's null-space repulsion, the objective and the first QP, on
# one float64 workspace ``fw`` and one int64 workspace ``iw`` laid out by :func:`layout`. The
# formulas and their order of operations are those of the kernels they fuse, written again
# here (a cached numba function that calls another module's kernel is not recompiled when
# that module changes): ``tasks.kernels._joint_bounds``, ``_radius_dense``,
# ``_radius_sparse``, ``_radius_sparse_stored``, ``_pick``, ``_damper_select``,
# ``_pair_geometry``, ``_damper_rows`` and ``robots.kernels._point_jacobians``; the tests hold
# the fused path to the numpy build (1e-12) and the laws' commands to it (1e-9, closed loop).

#: Slots of the scalars at the head of ``fw`` (after the objective's N_PRM parameters).
S_XI = N_PRM  # damper gain ξ, m/s
S_D_T = N_PRM + 1  # damper target d_s + margin, m
S_R0 = N_PRM + 2  # influence radius of a still obstacle, m
S_T_REACT = N_PRM + 3
S_R_MAX = N_PRM + 4
S_D_CRIT = N_PRM + 5
S_V_REP = N_PRM + 6  # repulsion speed, m/s
S_NULL_W = N_PRM + 7  # √(qp.null_repulsion)
S_K_POS = N_PRM + 8  # γ / dt of the joint bounds
S_DT = N_PRM + 9
S_BRAKING = N_PRM + 10
S_SLACK_W = N_PRM + 11  # the qp law's slack weights (2w, w) and box
S_SLACK_L = N_PRM + 12
S_SLACK_MAX = N_PRM + 13
S_PULL1 = N_PRM + 14  # hqp level 1's pull
S_RTOL = N_PRM + 15  # HQP_SLACK_RTOL
S_DAMPING = N_PRM + 16  # qp.damping (level 2)
S_PULL2 = N_PRM + 17  # HQP_LEVEL2_PULL
S_ZERO_ROW = N_PRM + 18
S_PIN_TOL = N_PRM + 19
S_REP_SPEED = N_PRM + 20  # out: a_v v_rep of hqp's null repulsion (0: no term)
S_SHIFT = N_PRM + 21  # out: level 2's damper relaxation s* + tol
S_SLACK = N_PRM + 22  # out: level 1's slack s*
S_PRIMAL_TOL = N_PRM + 23  # DAQP's primal tolerance (0: level 3 always to DAQP)
S_Z = N_PRM + 24  # out: level 3's z when solved in the kernel
S_L1_SHORTCUT = N_PRM + 25  # 1: hqp's level 1 in closed form when its optimum is interior
S_SIZE = N_PRM + 26

#: Flags of :func:`_prepare`.
FL_OBSTACLES = 1  # distances given (K, M > 0)
FL_STORED = 2  # normals from the stored (3, K, M) field n3, else from seg_a, seg_ab, po
FL_RADIUS_DENSE = 4  # influence radii from n3 on every pair (else the cloud's sparse rule)
FL_REDUCED = 8  # orientation lock
FL_QP = 16  # assemble the qp law's QP
FL_HQP = 32  # hqp: null repulsion, level 1 (when a damper row is real)

#: Slots of the head of ``iw``.
I_N, I_E, I_K, I_ROWS, I_P, I_CODE, I_N_EQ, I_R0, I_R = 0, 1, 2, 3, 4, 5, 6, 7, 8
I_HEAD = 9

#: Codes of the fused kernels, besides :func:`_assemble`'s 0 / 1 / 2.
CODE_BAD_SHAPE = 3  # distances of another region count, or a vector of another length
CODE_BAD_T = 4  # an axis parameter outside [0, 1] or NaN
CODE_NAN_STATE = 5  # q or dq_prev holds NaN (the joint bounds)


def layout(n, e_count, rows):
    """Offsets into ``fw`` of each buffer, and its size: a tuple of ints (see the names in
    ``QpWorkspace``). Shared by the kernels and the Python side."""
    nn = n * n
    v = n + 1
    c = rows + 3
    m1 = n + 1 + rows + 3
    m2 = n + rows + 3
    m3 = rows + 2 * n
    sizes = (
        S_SIZE,  # 0 scalars
        4 * n,  # 1 limits q_min, q_max, v_max, a_max
        e_count * n,  # 2 support
        2 * nn + 5 * n + 3,  # 3 objective pack
        v * v + v + c * v + 2 * m1,  # 4 qp / level 1 pack
        rows * n,  # 5 G
        rows,  # 6 h
        n,  # 7 lower
        n,  # 8 upper
        3 * rows,  # 9 d_rows, r_rows, t_rows
        3 * rows,  # 10 normals
        3 * rows * n,  # 11 point Jacobians
        3 * n,  # 12 repulsion Jacobian
        3,  # 13 repulsion normal
        nn,  # 14 H_obj
        n,  # 15 c_obj
        6 * n,  # 16 J (tool Jacobian copy)
        n,  # 17 dq_prev copy
        nn,  # 18 H1
        n,  # 19 c1
        nn,  # 20 zero H
        n,  # 21 zero c
        nn + n + c * n + 2 * m2,  # 22 level 2 pack
        nn,  # 23 N0
        nn,  # 24 N
        nn,  # 25 H3 flat
        n,  # 26 f3
        m3 * n,  # 27 G3 flat
        m3,  # 28 h3
        n,  # 29 dq_task
    )
    out = np.empty(len(sizes) + 1, dtype=np.int64)
    o = 0
    for i in range(len(sizes)):
        out[i] = o
        o += sizes[i]
    out[len(sizes)] = o
    return out


def _unpack_l2(pack, n, rows):
    """Views of level 2's pack: H2 (n, n), f2, C2 (rows + 3, n), bupper2, blower2."""
    return _unpack_qp(pack, n, rows + 3)


def _prepare(fw, iw, sense, J, T, p_d, R_d, v_d, w_d, q, q_post, dq_prev, Jw, pos, dist, t,
             n3, seg_a, seg_ab, po, vel, r_eff, near, flags):  # fmt: skip
    """Every piece of a QP law's tick into ``fw`` (see :func:`layout`), and with ``FL_QP`` the
    qp law's QP, with ``FL_HQP`` hqp's null repulsion and (a damper row being real) level 1.

    Args:
        fw, iw: the workspaces (``iw``: head, then ia (K), ib (K), frame ids (E), kk, jj,
            flat (rows each)); sense: (≥ n+1+R+3 + n+R+3 + R+2n,) intc, the levels' senses.
        J, T: (6, n) tool Jacobian, (4, 4) tool pose; p_d, R_d, v_d, w_d: the reference.
        q, q_post, dq_prev: (n,). Jw: (6, n) ``data.J``; pos: (F, 3) frame positions.
        dist, t: (K, M); n3: (3, K, M) stored normals (``FL_STORED``); seg_a, seg_ab: (K, 3),
            po: (M, 3) the geometry (else); vel: (M, 3) obstacle velocities; r_eff: (K, M)
            out, the influence radii. near: a cloud's block summary
            (``RegionDistances.near_blocks(r_max)``, (K, ceil(M / CLOUD_BLOCK)) int64), or
            (K, 0): the sparse rule's scans then visit only its counted blocks.

    Returns:
        ``code + 8 need1 + 16 p``: code 0, or :func:`_assemble`'s 1 / 2, or ``CODE_*`` (also
        in ``iw[I_CODE]``; p = 0 with an error code); need1 = 1 when hqp's level 1 was
        assembled and must be solved (with ``prm[S_L1_SHORTCUT]`` only when its optimum is
        not the closed-form one, else whenever p > 0); p the damper rows in use (also
        ``iw[I_P]``).
    """
    n = iw[I_N]
    e_count = iw[I_E]
    k_regions = iw[I_K]
    rows = iw[I_ROWS]
    o = layout(n, e_count, rows)
    prm = fw[o[0] : o[1]]
    lim = fw[o[1] : o[2]].reshape((4, n))
    support = fw[o[2] : o[3]].reshape((e_count, n))
    Ht, ct, Hr, cr, A_eq, b_eq = _unpack_obj(fw[o[3] : o[4]], n)
    G = fw[o[5] : o[6]].reshape((rows, n))
    h = fw[o[6] : o[7]]
    lower = fw[o[7] : o[8]]
    upper = fw[o[8] : o[9]]
    d_rows = fw[o[9] : o[9] + rows]
    r_rows = fw[o[9] + rows : o[9] + 2 * rows]
    t_rows = fw[o[9] + 2 * rows : o[10]]
    normals = fw[o[10] : o[11]].reshape((rows, 3))
    jac = fw[o[11] : o[12]].reshape((rows, 3, n))
    rep_J = fw[o[12] : o[13]].reshape((3, n))
    rep_n = fw[o[13] : o[14]]
    H_obj = fw[o[14] : o[15]].reshape((n, n))
    c_obj = fw[o[15] : o[16]]
    Jc = fw[o[16] : o[17]].reshape((6, n))
    dqp = fw[o[17] : o[18]]
    ia = iw[I_HEAD : I_HEAD + k_regions]
    ib = iw[I_HEAD + k_regions : I_HEAD + 2 * k_regions]
    fids = iw[I_HEAD + 2 * k_regions : I_HEAD + 2 * k_regions + e_count]
    b = I_HEAD + 2 * k_regions + e_count
    kk = iw[b : b + rows]
    jj = iw[b + rows : b + 2 * rows]
    flat = iw[b + 2 * rows : b + 3 * rows]
    iw[I_P] = 0
    prm[S_REP_SPEED] = 0.0
    if q.shape[0] != n or dq_prev.shape[0] != n or q_post.shape[0] != n or J.shape[1] != n:
        iw[I_CODE] = CODE_BAD_SHAPE
        return CODE_BAD_SHAPE
    reduced = (flags & FL_REDUCED) != 0
    n_eq = 3 if reduced else 0
    iw[I_N_EQ] = n_eq
    prm[4] = 1.0 if reduced else 0.0
    for i in range(6):
        for c in range(n):
            Jc[i, c] = J[i, c]
    # ---- joint bounds (tasks.kernels._joint_bounds)
    k_pos = prm[S_K_POS]
    dt = prm[S_DT]
    braking = prm[S_BRAKING] != 0.0
    for i in range(n):
        qi = q[i]
        prev = dq_prev[i]
        dqp[i] = prev
        if qi != qi or prev != prev:
            iw[I_CODE] = CODE_NAN_STATE
            return CODE_NAN_STATE
        a_max = lim[3, i]
        hi = max(lim[1, i] - qi, 0.0)
        lo = max(qi - lim[0, i], 0.0)
        reach_hi = hi * k_pos
        reach_lo = lo * k_pos
        if braking:
            a_dt = a_max * dt
            reach_hi = min(reach_hi, math.sqrt(a_dt * a_dt + 2.0 * a_max * hi) - a_dt)
            reach_lo = min(reach_lo, math.sqrt(a_dt * a_dt + 2.0 * a_max * lo) - a_dt)
        up = min(reach_hi, lim[2, i])
        down = min(reach_lo, lim[2, i])
        a_dt = a_max * dt
        upper[i] = min(up, max(prev + a_dt, -down))
        lower[i] = max(-down, min(prev - a_dt, up))
    # ---- damper rows
    p = 0
    if flags & FL_OBSTACLES:
        k_count = dist.shape[0]
        m_count = dist.shape[1]
        stored = (flags & FL_STORED) != 0
        bad = k_count != k_regions or t.shape[0] != k_count or t.shape[1] != m_count
        bad = bad or vel.shape[0] != m_count or r_eff.shape[0] != k_count
        bad = bad or r_eff.shape[1] != m_count
        if stored:
            bad = bad or n3.shape[1] != k_count or n3.shape[2] != m_count
        else:
            bad = bad or seg_a.shape[0] != k_count or seg_ab.shape[0] != k_count
            bad = bad or po.shape[0] != m_count
        if bad:
            iw[I_CODE] = CODE_BAD_SHAPE
            return CODE_BAD_SHAPE
        r0 = prm[S_R0]
        t_react = prm[S_T_REACT]
        r_max = prm[S_R_MAX]
        dense = (flags & FL_RADIUS_DENSE) != 0
        want_pick = (flags & FL_HQP) != 0
        d_crit = prm[S_D_CRIT]
        if dense:  # tasks.kernels._radius_dense
            for k in range(k_count):
                for j in range(m_count):
                    s = n3[0, k, j] * vel[j, 0] + n3[1, k, j] * vel[j, 1] + n3[2, k, j] * vel[j, 2]
                    s = max(s, 0.0) * t_react + r0
                    r_eff[k, j] = min(s, r_max)
        else:  # _radius_sparse_stored / _radius_sparse
            # With the cloud's summary a block of count 0 has every d >= r_max >= its reach:
            # r0 (the fill) is its radius and it holds no row, so both scans skip it.
            n_blocks = near.shape[1]
            summary = n_blocks > 0
            if summary and (near.shape[0] != k_count or n_blocks * CLOUD_BLOCK < m_count):
                iw[I_CODE] = CODE_BAD_SHAPE
                return CODE_BAD_SHAPE
            reach = np.empty(m_count)
            moving = False
            for j in range(m_count):
                v = math.sqrt(vel[j, 0] * vel[j, 0] + vel[j, 1] * vel[j, 1] + vel[j, 2] * vel[j, 2])
                reach[j] = min(v * t_react + r0, r_max)
                moving = moving or reach[j] > r0
            for k in range(k_count):
                for bi in range(n_blocks if summary else 1):
                    if summary and near[k, bi] == 0:
                        continue  # r_eff not written: a summarised cloud's is not kept
                    j0 = bi * CLOUD_BLOCK if summary else 0
                    j1 = min(j0 + CLOUD_BLOCK, m_count) if summary else m_count
                    r_eff[k, j0:j1] = r0
                    if moving:
                        for j in range(j0, j1):
                            rj = reach[j]
                            if rj > r0 and dist[k, j] < rj:
                                if stored:
                                    nx, ny, nz = n3[0, k, j], n3[1, k, j], n3[2, k, j]
                                else:
                                    nx, ny, nz = _pair_normal(seg_a, seg_ab, po, t, k, j)
                                s = nx * vel[j, 0] + ny * vel[j, 1] + nz * vel[j, 2]
                                s = max(s, 0.0) * t_react + r0
                                r_eff[k, j] = min(s, r_max)
        # One pass over the pairs inside their radius: _damper_select's capped insertion,
        # the most activated pair (_pick's first least s) and the first closest of them (the
        # pair of least d overall whenever some s <= 0: d <= d_crit < r), in flat order.
        best_d = np.inf
        best_d_at = 0
        s_best = np.inf
        best = 0
        cap = rows
        blocked = not dense and near.shape[1] > 0
        for k in range(k_count):
            for bi in range(near.shape[1] if blocked else 1):
                if blocked and near[k, bi] == 0:
                    continue
                j0 = bi * CLOUD_BLOCK if blocked else 0
                j1 = min(j0 + CLOUD_BLOCK, m_count) if blocked else m_count
                for j in range(j0, j1):
                    d = dist[k, j]
                    r = r_eff[k, j]
                    if not d < r:
                        continue
                    if want_pick:
                        if d < best_d:
                            best_d = d
                            best_d_at = k * m_count + j
                        s = (d - d_crit) / (r - d_crit)
                        if s < s_best:
                            s_best = s
                            best = k * m_count + j
                    if p < cap or d < d_rows[p - 1]:
                        i = p if p < cap else cap - 1
                        while i > 0 and d_rows[i - 1] > d:
                            d_rows[i] = d_rows[i - 1]
                            flat[i] = flat[i - 1]
                            i -= 1
                        d_rows[i] = d
                        flat[i] = k * m_count + j
                        if p < cap:
                            p += 1
        if s_best <= 0.0:
            best = best_d_at
        flat[:p] = np.sort(flat[:p])
        for i in range(p):
            f = flat[i]
            k = f // m_count
            j = f % m_count
            kk[i] = k
            jj[i] = j
            d_rows[i] = dist[k, j]
            r_rows[i] = r_eff[k, j]
            t_rows[i] = t[k, j]
            if not (t_rows[i] >= 0.0 and t_rows[i] <= 1.0):
                iw[I_CODE] = CODE_BAD_T
                return CODE_BAD_T
        # normals (stored: RegionDistances._normals3; else tasks.kernels._pair_geometry)
        for i in range(p):
            k = kk[i]
            j = jj[i]
            if stored:
                normals[i, 0] = n3[0, k, j]
                normals[i, 1] = n3[1, k, j]
                normals[i, 2] = n3[2, k, j]
            else:
                nx, ny, nz = _pair_normal(seg_a, seg_ab, po, t, k, j)
                normals[i, 0] = nx
                normals[i, 1] = ny
                normals[i, 2] = nz
        # point Jacobians (robots.kernels._point_jacobians, batched), then the rows
        for i in range(p):
            _region_jacobian(Jw, pos, fids, support, ia, ib, kk[i], t_rows[i], True, jac[i])
        xi = prm[S_XI]
        d_t = prm[S_D_T]
        for i in range(p):
            n0, n1, n2 = normals[i, 0], normals[i, 1], normals[i, 2]
            for c in range(n):
                G[i, c] = -(n0 * jac[i, 0, c] + n1 * jac[i, 1, c] + n2 * jac[i, 2, c])
            j = jj[i]
            v = n0 * vel[j, 0] + n1 * vel[j, 1] + n2 * vel[j, 2]
            h[i] = (d_rows[i] - d_t) * (xi / (r_rows[i] - d_t)) - v
        # hqp's null-space repulsion (QpWorkspace._null_repulsion), its pair picked above
        if want_pick and prm[S_NULL_W] > 0.0 and k_count * m_count > 0:
            if s_best < 1.0:  # (no pair inside its radius when min d >= r_max >= r)
                a_v = 1.0 if s_best <= 0.0 else 0.5 * (1.0 + math.cos(math.pi * s_best))
                if a_v > 0.0:
                    k = best // m_count
                    j = best % m_count
                    tb = t[k, j]
                    if not (tb >= 0.0 and tb <= 1.0):
                        iw[I_CODE] = CODE_BAD_T
                        return CODE_BAD_T
                    if stored:
                        rep_n[0], rep_n[1], rep_n[2] = n3[0, k, j], n3[1, k, j], n3[2, k, j]
                    else:
                        rep_n[0], rep_n[1], rep_n[2] = _pair_normal(seg_a, seg_ab, po, t, k, j)
                    _region_jacobian(Jw, pos, fids, support, ia, ib, k, tb, False, rep_J)
                    prm[S_REP_SPEED] = a_v * prm[S_V_REP]
    for i in range(p, rows):
        for c in range(n):
            G[i, c] = 0.0
        h[i] = 1.0
    iw[I_P] = p
    # ---- objective, then the first QP
    ok = _objective_h(J, T, p_d, R_d, v_d, w_d, q, q_post, dq_prev, prm, Ht, ct, Hr, cr,
                      A_eq, b_eq)  # fmt: skip
    code = 0
    speed = prm[S_REP_SPEED]
    if speed > 0.0:
        _add_repulsion_h(Hr, cr, rep_J, rep_n, speed, prm[S_NULL_W], H_obj, c_obj)
    else:
        for i in range(n):
            c_obj[i] = cr[i]
            for c in range(n):
                H_obj[i, c] = Hr[i, c]
    need1 = 0
    if flags & FL_HQP:
        if p > 0 and n_eq == 0 and prm[S_L1_SHORTCUT] != 0.0:
            # Level 1's optimum in closed form when it is the unconstrained one: its objective
            # s² + s + pull ‖q̇ − q̇_prev‖² is least, over the box and s ≥ 0, at s = 0 and
            # q̇ = clip(q̇_prev); if that point meets every damper row it is the optimum, and
            # s* = 0 exactly (DAQP's answer: the bound s ≥ 0 active).
            need1 = 0
            for i in range(n):
                if not lower[i] <= upper[i]:
                    need1 = 1
            if need1 == 0:
                for i in range(p):
                    acc = 0.0
                    for c in range(n):
                        acc += G[i, c] * min(max(dq_prev[c], lower[c]), upper[c])
                    if not acc <= h[i]:
                        need1 = 1
                        break
        elif p > 0:
            need1 = 1
        if need1:
            pull = prm[S_PULL1]
            H1 = fw[o[18] : o[19]].reshape((n, n))
            c1 = fw[o[19] : o[20]]
            Z = fw[o[20] : o[21]].reshape((n, n))
            z = fw[o[21] : o[22]]
            for i in range(n):
                c1[i] = dq_prev[i] * (-2.0 * pull)
            H, f, C, bupper, blower = _unpack_qp(fw[o[4] : o[5]], n + 1, rows + 3)
            code = _assemble_h(H1, c1, Z, z, G, h, lower, upper, A_eq, b_eq, n_eq, 2.0, 1.0,
                               prm[S_SLACK_MAX], H, f, C, bupper, blower, sense)  # fmt: skip
    elif flags & FL_QP:
        H, f, C, bupper, blower = _unpack_qp(fw[o[4] : o[5]], n + 1, rows + 3)
        code = _assemble_h(Ht, ct, Hr, cr, G, h, lower, upper, A_eq, b_eq, n_eq,
                           prm[S_SLACK_W], prm[S_SLACK_L], prm[S_SLACK_MAX], H, f, C, bupper,
                           blower, sense)  # fmt: skip
    if not ok:
        code = 1
    iw[I_CODE] = code
    return code + 8 * need1 + 16 * p


def _region_jacobian(Jw, pos, fids, support, ia, ib, k, ti, batched, out):
    """robots.kernels._point_jacobians for one point into out (3, n)."""
    n = Jw.shape[1]
    ea = ia[k]
    eb = ib[k]
    fa = fids[ea]
    fb = fids[eb]
    for c in range(n):
        wx, wy, wz = Jw[3, c], Jw[4, c], Jw[5, c]
        px, py, pz = pos[fa, 0], pos[fa, 1], pos[fa, 2]
        s = support[ea, c]
        ax = (Jw[0, c] + (wy * pz - wz * py)) * s
        ay = (Jw[1, c] + (wz * px - wx * pz)) * s
        az = (Jw[2, c] + (wx * py - wy * px)) * s
        if ea == eb:
            out[0, c] = ax
            out[1, c] = ay
            out[2, c] = az
            continue
        px, py, pz = pos[fb, 0], pos[fb, 1], pos[fb, 2]
        s = support[eb, c]
        bx = (Jw[0, c] + (wy * pz - wz * py)) * s
        by = (Jw[1, c] + (wz * px - wx * pz)) * s
        bz = (Jw[2, c] + (wx * py - wy * px)) * s
        if batched:
            out[0, c] = (bx - ax) * ti + ax
            out[1, c] = (by - ay) * ti + ay
            out[2, c] = (bz - az) * ti + az
        else:
            u = 1.0 - ti
            out[0, c] = u * ax + ti * bx
            out[1, c] = u * ay + ti * by
            out[2, c] = u * az + ti * bz


def _level2_fused(fw, iw, sense, x1):
    """hqp after level 1: s* = max(x1[n], 0) (0 without a real damper row, x1 unread), the
    relaxation ``s* + RTOL (s* + ξ)``, the null basis of J into N0 and level 2 into its pack
    (``hqp_slack_tolerance``, ``hqp_null_basis``, ``build_hqp_level2``). Returns as
    :func:`_assemble`; ``iw[I_R0]``: the basis' columns."""
    n = iw[I_N]
    rows = iw[I_ROWS]
    o = layout(n, iw[I_E], rows)
    prm = fw[o[0] : o[1]]
    slack = 0.0
    if iw[I_P] > 0:
        slack = max(x1[n], 0.0)
    tol = prm[S_RTOL] * (slack + prm[S_XI])
    shift = slack + tol
    prm[S_SLACK] = slack
    prm[S_SHIFT] = shift
    Ht, ct, _, _, A_eq, b_eq = _unpack_obj(fw[o[3] : o[4]], n)
    Jc = fw[o[16] : o[17]].reshape((6, n))
    N0 = fw[o[23] : o[24]].reshape((n, n))
    r0 = _hqp_null_h(Jc, N0)
    iw[I_R0] = r0
    G = fw[o[5] : o[6]].reshape((rows, n))
    h = fw[o[6] : o[7]]
    lower = fw[o[7] : o[8]]
    upper = fw[o[8] : o[9]]
    dqp = fw[o[17] : o[18]]
    H2, f2, C2, bu2, bl2 = _unpack_l2(fw[o[22] : o[23]], n, rows)
    s2 = sense[n + 1 + rows + 3 : n + 1 + rows + 3 + n + rows + 3]
    return _assemble_level2_h(Ht, ct, N0, r0, prm[S_DAMPING], prm[S_PULL2], dqp, G, h, shift,
                              lower, upper, A_eq, b_eq, iw[I_N_EQ], H2, f2, C2, bu2, bl2,
                              s2)  # fmt: skip


def _level3_fused(fw, iw, x2):
    """hqp after level 2: q̇_task = x2[:n] and level 3 (``hqp_level3_basis`` +
    ``build_hqp_level3``) into its buffers; returns r (0: skip the level), also in
    ``iw[I_R]``, or -1 when a one-dimensional level 3 was solved here (with
    ``prm[S_PRIMAL_TOL]`` > 0): q̇_task then holds the command, z is ``prm[S_Z]``."""
    n = iw[I_N]
    rows = iw[I_ROWS]
    o = layout(n, iw[I_E], rows)
    prm = fw[o[0] : o[1]]
    dq = fw[o[29] : o[30]]
    for i in range(n):
        dq[i] = x2[i]
    r0 = iw[I_R0]
    iw[I_R] = 0
    if r0 == 0:
        return 0
    G = fw[o[5] : o[6]].reshape((rows, n))
    h = fw[o[6] : o[7]]
    lower = fw[o[7] : o[8]]
    upper = fw[o[8] : o[9]]
    H_obj = fw[o[14] : o[15]].reshape((n, n))
    c_obj = fw[o[15] : o[16]]
    N0 = fw[o[23] : o[24]].reshape((n, n))
    N = fw[o[24] : o[25]].reshape((n, n))
    r = _level3_h(G, h, prm[S_SHIFT], dq, N0, r0, lower, upper, H_obj, c_obj, prm[S_ZERO_ROW],
                  prm[S_PIN_TOL], N, fw[o[25] : o[26]], fw[o[26] : o[27]], fw[o[27] : o[28]],
                  fw[o[28] : o[29]])  # fmt: skip
    iw[I_R] = r
    if r == 1 and prm[S_PRIMAL_TOL] > 0.0:
        # One redundant direction (the iiwa): min ½ H z² + f z, G z ≤ h over a line, whose
        # answer DAQP's active set reaches in one step: the unconstrained z when no row is
        # violated by more than its primal tolerance, else the tightest bound on the
        # violated side (z = 0 is feasible: every h ≥ 0).
        m = rows + 2 * n
        Gz = fw[o[27] : o[27] + m]
        hz = fw[o[28] : o[28] + m]
        z = -fw[o[26]] / fw[o[25]]
        tol = prm[S_PRIMAL_TOL]
        worst = 0.0
        for i in range(m):
            worst = max(worst, Gz[i] * z - hz[i])
        if worst > tol:
            lo = -np.inf
            hi = np.inf
            for i in range(m):
                g = Gz[i]
                if g > 0.0:
                    hi = min(hi, hz[i] / g)
                elif g < 0.0:
                    lo = max(lo, hz[i] / g)
            if not lo <= hi:
                return r  # crossed (round-off): left to DAQP
            z = min(max(z, lo), hi)
        N = fw[o[24] : o[25]].reshape((n, n))
        for i in range(n):
            dq[i] = dq[i] + N[i, 0] * z
        prm[S_Z] = z
        iw[I_R] = 0
        return -1
    return r


def _command(fw, iw, z, out):
    """out (n,) = q̇_task + N[:, :r] z (z unread when r = 0)."""
    n = iw[I_N]
    o = layout(n, iw[I_E], iw[I_ROWS])
    dq = fw[o[29] : o[30]]
    N = fw[o[24] : o[25]].reshape((n, n))
    r = iw[I_R]
    for i in range(n):
        s = 0.0
        for k in range(r):
            s += N[i, k] * z[k]
        out[i] = dq[i] + s if r else dq[i]


_add_repulsion_h = _add_repulsion
_hqp_null_h = _hqp_null
_assemble_level2_h = _assemble_level2
_level3_h = _level3


# --------------------------------------------------------------------------- compilation

_HELPERS = ("_log3", "_rot_error", "_cholesky", "_jacobi_min_eig", "_task_damping_sq",
            "_level3_rows", "_unpack_obj", "_unpack_qp", "_unpack_l2", "layout", "_pair_normal",
            "_region_jacobian")  # fmt: skip
#: Kernels also called from other kernels, compiled as helpers too under ``<name>_h``.
_SHARED = ("_objective", "_assemble", "_add_repulsion", "_hqp_null", "_assemble_level2", "_level3")
#: Fused kernels, compiled lazily for the types of their warm-up calls (QpWorkspace).
_FUSED = ("prepare", "level2_fused", "level3_fused", "command")
#: Fused kernels that take any layout of their inputs (the JIT compiles the fused kernels
#: lazily, for each new combination of layouts): the ahead-of-time build gives each a strided
#: variant of every argument but these, the workspaces their bodies reshape (robots.aot).
AOT_GENERAL = {"prepare": (0, 1, 2), "level2_fused": (0, 1, 2), "level3_fused": (0, 1),
               "command": (0, 1)}  # fmt: skip
_jitted: SimpleNamespace | None = None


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


def jit_kernels() -> SimpleNamespace:
    """The compiled kernels, by name without the leading underscore.

    The first call imports numba and compiles every kernel for its one explicit signature
    (or loads it from numba's cache), then closes it to further compilation: any float64
    array of the right rank (any layout, read-only or not) is accepted at no extra cost.
    """
    global _jitted
    if _jitted is None:
        import numba  # deferred: importing the laws must not import numba

        import tasks.kernels

        tasks.kernels.kernels()  # the shared helper's callees, compiled in their own module
        space = globals()
        options = {"cache": True, "nogil": True, "error_model": "numpy"}
        for name in _HELPERS:
            fn = space[name]  # a shared helper may already be compiled elsewhere
            space[name] = numba.njit(**options)(getattr(fn, "py_func", fn))
        for name in _SHARED:
            space[name + "_h"] = numba.njit(**options)(space[name])
        compiled = {}
        for name in _FUSED:
            compiled[name] = numba.njit(**options)(space["_" + name])
        for name, sig in _signatures(numba).items():
            fn = numba.njit(sig, **options)(space["_" + name])
            fn.disable_compile()
            compiled[name] = fn
        _jitted = SimpleNamespace(**compiled)
    return _jitted


def kernels() -> SimpleNamespace:
    """The kernels, from the ahead-of-time extension or else :func:`jit_kernels`."""
    return _aot.kernels_of(__name__, jit_kernels)


def warmup() -> None:
    """Load (ahead of time) or compile every kernel; idempotent, call it off the tick."""
    kernels()


register_warmup(warmup)
