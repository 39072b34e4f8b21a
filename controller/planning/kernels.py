"""A compiled sample of a path reference: arc length → parameter, point and unit tangent.

The service samples its reference once per tick (docs/architecture.md §2). Written with
numpy scalars, :meth:`PiecewiseBezier.param_at_arc_length` (Newton on the Gauss–Legendre
arc length) plus ``eval`` and ``unit_tangent`` cost ~30 µs a tick; this kernel does the same
arithmetic in one compiled call (~2 µs). The numpy methods stay the reference
(``tests/test_reference.py`` holds the kernel to them).

The first :func:`kernels` call loads it from the ahead-of-time extension (``robots.aot``) or
has numba compile it (:func:`jit_kernels`), never at import; ``robots.kernels``'
warm-up compiles it when a robot model is built.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from robots import aot as _aot
from robots.kernels import register_warmup

__all__ = ["kernels", "warmup"]


def _path_sample(knots, pcoef, cp, gl_x, gl_w, m, s_m, length, tiny, out):
    """``out = [u, p (3), unit tangent (3)]`` at arc length ``s_m``; False when the tangent
    is shorter than ``tiny`` (the caller takes the one-sided limit), else True.

    Args:
        knots: (n m + 1,) arc length at each of the m intervals of every piece, m.
        pcoef: (n, 4, 3) power coefficients of each piece; cp: (n, 4, 3) control points.
        gl_x, gl_w: Gauss–Legendre nodes and weights on [-1, 1].
    """
    n_pieces = pcoef.shape[0]
    s_m = min(max(s_m, 0.0), length)
    # searchsorted(knots, s_m, side="right") - 1, clamped to [0, len - 2]
    lo_i, hi_i = 0, knots.shape[0]
    while lo_i < hi_i:
        mid = (lo_i + hi_i) // 2
        if knots[mid] <= s_m:
            lo_i = mid + 1
        else:
            hi_i = mid
    k = min(max(lo_i - 1, 0), knots.shape[0] - 2)
    piece = k // m
    d0x, d0y, d0z = pcoef[piece, 1, 0], pcoef[piece, 1, 1], pcoef[piece, 1, 2]
    d1x, d1y, d1z = 2.0 * pcoef[piece, 2, 0], 2.0 * pcoef[piece, 2, 1], 2.0 * pcoef[piece, 2, 2]
    d2x, d2y, d2z = 3.0 * pcoef[piece, 3, 0], 3.0 * pcoef[piece, 3, 1], 3.0 * pcoef[piece, 3, 2]
    x0 = (k - piece * m) / m
    lo, hi = x0, x0 + 1.0 / m
    ds = knots[k + 1] - knots[k]
    x = lo + ((s_m - knots[k]) / ds if ds > 0 else 0.0) / m
    tol = 1e-13 * max(1.0, length)
    for _ in range(50):
        half = 0.5 * (x - x0)
        acc = 0.0
        for i in range(gl_x.shape[0]):
            node = x0 + half * (gl_x[i] + 1.0)
            dx = d0x + node * (d1x + node * d2x)
            dy = d0y + node * (d1y + node * d2y)
            dz = d0z + node * (d1z + node * d2z)
            acc += math.sqrt(dx * dx + dy * dy + dz * dz) * gl_w[i]
        f = knots[k] + half * acc - s_m
        if abs(f) <= tol:
            break
        if f > 0:
            hi = x
        else:
            lo = x
        dx = d0x + x * (d1x + x * d2x)
        dy = d0y + x * (d1y + x * d2y)
        dz = d0z + x * (d1z + x * d2z)
        speed = math.sqrt(dx * dx + dy * dy + dz * dz)
        step = x - f / speed if speed > 0 else math.nan
        x = step if lo < step < hi else 0.5 * (lo + hi)
    u = piece + x
    out[0] = u
    # eval(u): the cubic at the local parameter, Bernstein form
    i = min(max(math.floor(u), 0), n_pieces - 1)
    s = min(max(u - i, 0.0), 1.0)
    r = 1.0 - s
    b0, b1, b2, b3 = math.pow(r, 3.0), 3 * s * r * r, 3 * s * s * r, math.pow(s, 3.0)
    for c in range(3):
        out[1 + c] = b0 * cp[i, 0, c] + b1 * cp[i, 1, c] + b2 * cp[i, 2, c] + b3 * cp[i, 3, c]
    # unit_tangent(u): dB/du from the power form
    tx = pcoef[i, 1, 0] + s * (2.0 * pcoef[i, 2, 0] + 3.0 * s * pcoef[i, 3, 0])
    ty = pcoef[i, 1, 1] + s * (2.0 * pcoef[i, 2, 1] + 3.0 * s * pcoef[i, 3, 1])
    tz = pcoef[i, 1, 2] + s * (2.0 * pcoef[i, 2, 2] + 3.0 * s * pcoef[i, 3, 2])
    norm = math.sqrt(tx * tx + ty * ty + tz * tz)
    if not norm > tiny:
        return False
    out[4] = tx / norm
    out[5] = ty / norm
    out[6] = tz / norm
    return True


_jitted: SimpleNamespace | None = None


def jit_kernels() -> SimpleNamespace:
    """The compiled kernel (``path_sample``), compiled or loaded from numba's cache once."""
    global _jitted
    if _jitted is None:
        import numba  # deferred: importing the planner must not import numba

        fn = numba.njit(cache=True, nogil=True, error_model="numpy")(_path_sample)
        knots = np.array([0.0, 0.5, 1.0])
        coef = np.zeros((1, 4, 3))
        coef[0, 1, 0] = 1.0
        x, w = np.polynomial.legendre.leggauss(8)
        fn(knots, coef, coef.copy(), x, w, 2, 0.25, 1.0, 1e-12, np.zeros(7))
        fn.disable_compile()
        _jitted = SimpleNamespace(path_sample=fn)
    return _jitted


def kernels() -> SimpleNamespace:
    """The kernels, from the ahead-of-time extension or else :func:`jit_kernels`."""
    return _aot.kernels_of(__name__, jit_kernels)


def warmup() -> None:
    """Load (ahead of time) or compile the kernel; idempotent, call it off the tick."""
    kernels()


register_warmup(warmup)
