"""Compiled kernels of RobotModel's region point Jacobians, and the warm-up registry.

A point p rigidly carried by the link of joint k moves with ``sum_{i <= k} (v_i + w_i x p) dq_i``
where ``[v_i; w_i]`` is column i of pinocchio's ``data.J`` (each joint's spatial axis at the
world origin, world axes, after ``computeJointJacobians``). The kernels build a region axis
point's (3, n) Jacobian from that and the axis endpoints' positions, without asking pinocchio
for any frame Jacobian (docs/architecture.md §2: one kinematic update per tick).

The first :func:`kernels` call loads them from the ahead-of-time extension (``robots.aot``),
or imports numba and compiles them (:func:`jit_kernels`), never at import. :func:`warmup_all`
(called by ``RobotModel.__init__``) compiles these kernels and runs every warm-up registered
with :func:`register_warmup` (``tasks.kernels`` registers its own when it is imported), so the
tick never compiles. ``robots`` imports nothing from ``tasks``: the registry points the other
way.
"""

from __future__ import annotations

from collections.abc import Callable
from types import SimpleNamespace

import numpy as np

from robots import aot as _aot

__all__ = ["kernels", "register_warmup", "warmup_all"]

_warmups: list[Callable[[], None]] = []
_warmed_up = False


def register_warmup(fn: Callable[[], None]) -> None:
    """Have :func:`warmup_all` call ``fn``; called at once when a model was built already."""
    if fn not in _warmups:
        _warmups.append(fn)
        if _warmed_up:
            fn()


def _endpoint_column(J, pos, support, e, fid, c):
    """Column c of endpoint e's linear Jacobian: ``support (v_c + w_c x p)``."""
    px, py, pz = pos[fid, 0], pos[fid, 1], pos[fid, 2]
    wx, wy, wz = J[3, c], J[4, c], J[5, c]
    s = support[e, c]
    return (
        (J[0, c] + (wy * pz - wz * py)) * s,
        (J[1, c] + (wz * px - wx * pz)) * s,
        (J[2, c] + (wx * py - wy * px)) * s,
    )


def _point_jacobians(J, pos, frame_ids, support, ia, ib, kk, t, batched, out):
    """(P, 3, n) Jacobians of the axis points ``a_k + t (b_k - a_k)`` into ``out``.

    Args:
        J: (6, n) ``data.J`` (any layout). pos: (F, 3) frame positions (any strides).
        frame_ids: (E,) frame of each endpoint; support: (E, n) 1 where joint c moves it.
        ia, ib: (K,) endpoint index of each region's a and b.
        kk: (P,) regions; t: (P,) axis parameters.
        batched: ``J_a + t (J_b - J_a)`` (else ``(1 - t) J_a + t J_b``, and ``J_a`` for a
            sphere), the two roundings of RobotModel's batched and single queries.

    Returns:
        0, or 1 when a region index is out of range, 2 when a t is outside [0, 1] or NaN.
    """
    n_regions = ia.shape[0]
    n = J.shape[1]
    for i in range(kk.shape[0]):
        if kk[i] < 0 or kk[i] >= n_regions:
            return 1
    for i in range(kk.shape[0]):
        if not (t[i] >= 0.0 and t[i] <= 1.0):
            return 2
    for i in range(kk.shape[0]):
        k = kk[i]
        ti = t[i]
        ea = ia[k]
        eb = ib[k]
        fa = frame_ids[ea]
        fb = frame_ids[eb]
        for c in range(n):
            ax, ay, az = _endpoint_column(J, pos, support, ea, fa, c)
            if ea == eb:
                out[i, 0, c] = ax
                out[i, 1, c] = ay
                out[i, 2, c] = az
                continue
            bx, by, bz = _endpoint_column(J, pos, support, eb, fb, c)
            if batched:
                out[i, 0, c] = (bx - ax) * ti + ax
                out[i, 1, c] = (by - ay) * ti + ay
                out[i, 2, c] = (bz - az) * ti + az
            else:
                u = 1.0 - ti
                out[i, 0, c] = u * ax + ti * bx
                out[i, 1, c] = u * ay + ti * by
                out[i, 2, c] = u * az + ti * bz
    return 0


_jitted: SimpleNamespace | None = None


def _general(x: np.ndarray, writable: bool) -> np.ndarray:
    """A strided (numba layout 'A') copy of ``x``, read-only unless ``writable``: compiled
    for it, a kernel takes any array of that dtype and rank without compiling again."""
    big = np.zeros(tuple(2 * n for n in x.shape), dtype=x.dtype)
    view = big[(slice(None, None, 2),) * x.ndim]  # every axis strided: never contiguous
    view[...] = x
    view.setflags(write=writable)
    return view


def jit_kernels() -> SimpleNamespace:
    """The compiled kernels (``point_jacobians``).

    The first call imports numba, compiles them (or loads them from numba's cache) for
    general array types, runs them once and closes them to further compilation.
    """
    global _jitted
    if _jitted is None:
        import numba  # deferred: importing robots must not import numba

        space = globals()
        options = {"cache": True, "nogil": True, "error_model": "numpy"}
        space["_endpoint_column"] = numba.njit(**options)(_endpoint_column)
        fn = numba.njit(**options)(_point_jacobians)
        ro = lambda x: _general(np.asarray(x), False)  # noqa: E731
        ids = ro(np.zeros(2, dtype=np.int64))
        for batched in (False, True):
            args = (
                ro(np.zeros((6, 2))), ro(np.zeros((2, 3))), ids, ro(np.ones((2, 2))), ids, ids,
                ids, ro(np.zeros(2)), batched, _general(np.zeros((2, 3, 2)), True),
            )  # fmt: skip
            fn(*args)  # general: any layout, read-only inputs
            # and exact for the model's own arrays: data.J (F), the frame positions (strided,
            # writable), the rest C-contiguous writable
            rest = tuple(np.array(x) if isinstance(x, np.ndarray) else x for x in args[2:])
            fn(np.zeros((6, 2)), np.zeros((2, 3)), *rest)
            fn(np.asfortranarray(np.zeros((6, 2))), _general(np.zeros((2, 3)), True), *rest)
        fn.disable_compile()
        space["_point_jacobians"] = fn
        _jitted = SimpleNamespace(point_jacobians=fn)
    return _jitted


def kernels() -> SimpleNamespace:
    """The kernels, from the ahead-of-time extension or else :func:`jit_kernels`."""
    return _aot.kernels_of(__name__, jit_kernels)


def warmup_all() -> None:
    """Compile the robot kernels, then run every registered warm-up (off the tick)."""
    global _warmed_up
    kernels()
    _warmed_up = True
    for fn in list(_warmups):
        fn()
