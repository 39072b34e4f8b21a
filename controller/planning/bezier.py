"""Cubic Bézier smoothing of a planned path (paper eqs. 5–11, docs/architecture.md §4).

A cubic is ``B(s) = C0(1−s)³ + 3C1 s(1−s)² + 3C2 s²(1−s) + C3 s³``, s ∈ [0, 1]. With C0 and
C3 fixed to the path's ends the least-squares inner points are
``[C1; C2] = S2⁺ (X − S1 [C0; C3])`` with rows ``S1 = [(1−s)³, s³]`` and
``S2 = [3s(1−s)², 3s²(1−s)]`` (the printed matrices have typos). A single cubic can cut into
an obstacle's region: :func:`smooth_path` then splits the path into cubic pieces joined with a
shared point and a shared tangent direction (C¹ in arc length) until every piece is clear.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from controller.errors import ConfigError, PlanningError
from controller.planning.apf import StaticObstacle

_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)
_ARC_INTERVALS_PER_PIECE = 32
_CURVATURE_SAMPLES_PER_PIECE = 1000


def _as_s(s: float | np.ndarray) -> tuple[np.ndarray, bool]:
    arr = np.asarray(s, dtype=float)
    return arr.reshape(-1), arr.ndim == 0


@dataclass(frozen=True)
class CubicBezier:
    """A cubic Bézier curve in 3-D.

    Attributes:
        control_points: (4, 3) control points C0..C3, m.
    """

    control_points: np.ndarray

    def __post_init__(self) -> None:
        cp = np.asarray(self.control_points, dtype=float)
        if cp.shape != (4, 3) or not np.all(np.isfinite(cp)):
            raise ConfigError("CubicBezier.control_points", self.control_points, "a finite (4, 3)")
        cp = cp.copy()
        cp.setflags(write=False)
        object.__setattr__(self, "control_points", cp)

    @property
    def start_m(self) -> np.ndarray:
        """C0, (3,)."""
        return self.control_points[0]

    @property
    def end_m(self) -> np.ndarray:
        """C3, (3,)."""
        return self.control_points[3]

    def eval(self, s: float | np.ndarray) -> np.ndarray:
        """Point B(s): (3,) for a scalar s, (K, 3) for an array of K values."""
        ss, scalar = _as_s(s)
        u = 1.0 - ss
        basis = np.stack([u**3, 3 * ss * u**2, 3 * ss**2 * u, ss**3], axis=1)
        out = basis @ self.control_points
        return out[0] if scalar else out

    def derivative(self, s: float | np.ndarray) -> np.ndarray:
        """dB/ds: (3,) or (K, 3)."""
        ss, scalar = _as_s(s)
        u = 1.0 - ss
        d = np.diff(self.control_points, axis=0)  # (3, 3)
        basis = np.stack([3 * u**2, 6 * ss * u, 3 * ss**2], axis=1)
        out = basis @ d
        return out[0] if scalar else out

    def second_derivative(self, s: float | np.ndarray) -> np.ndarray:
        """d²B/ds²: (3,) or (K, 3)."""
        ss, scalar = _as_s(s)
        dd = np.diff(self.control_points, n=2, axis=0)  # (2, 3)
        basis = np.stack([6 * (1.0 - ss), 6 * ss], axis=1)
        out = basis @ dd
        return out[0] if scalar else out

    def power_coefficients(self) -> np.ndarray:
        """(4, 3) a0..a3 with B(s) = a0 + a1 s + a2 s² + a3 s³."""
        c0, c1, c2, c3 = self.control_points
        return np.array(
            [c0, 3 * (c1 - c0), 3 * (c2 - 2 * c1 + c0), c3 - 3 * c2 + 3 * c1 - c0], dtype=float
        )

    def start_direction(self) -> np.ndarray:
        """Unit tangent at s = 0, from the first control point distinct from C0, (3,)."""
        return _first_direction(self.control_points)

    def end_direction(self) -> np.ndarray:
        """Unit tangent at s = 1, (3,)."""
        return -_first_direction(self.control_points[::-1])

    def closest(self, point_m: np.ndarray) -> tuple[float, float]:
        """Exact distance from a point to the curve, and the parameter where it is attained.

        The stationary points of |B(s) − p|² are the real roots of the quintic
        (B(s) − p)·B'(s) in [0, 1]; they are compared with the ends (and, as a guard against
        root-finding loss, with a coarse grid).
        """
        p = np.asarray(point_m, dtype=float)
        a = self.power_coefficients()
        a[0] = a[0] - p
        da = a[1:] * np.arange(1, 4)[:, None]
        poly = np.zeros(6)
        for k in range(3):
            poly += np.polynomial.polynomial.polymul(a[:, k], da[:, k])
        poly = np.polynomial.polynomial.polytrim(poly, tol=0.0)
        candidates = [np.linspace(0.0, 1.0, 33)]
        if len(poly) > 1:
            roots = np.polynomial.polynomial.polyroots(poly)
            real = roots.real[np.abs(roots.imag) <= 1e-7 * (1.0 + np.abs(roots.real))]
            candidates.append(np.clip(real, 0.0, 1.0))
        s = np.concatenate(candidates)
        dist = np.linalg.norm(self.eval(s) - p, axis=1)
        i = int(np.argmin(dist))
        return float(dist[i]), float(s[i])


def _first_direction(cp: np.ndarray) -> np.ndarray:
    scale = max(1.0, float(np.max(np.abs(cp))))
    for k in (1, 2, 3):
        d = cp[k] - cp[0]
        n = float(np.linalg.norm(d))
        if n > 1e-12 * scale:
            return d / n
    return np.zeros(3)


def chord_length_parameters(points_m: np.ndarray) -> np.ndarray:
    """Chord-length parameters of a polyline (N,) in [0, 1], s_0 = 0, s_{N-1} = 1.

    Raises:
        ConfigError: The polyline has zero length.
    """
    seg = np.linalg.norm(np.diff(points_m, axis=0), axis=1)
    total = float(seg.sum())
    if not total > 0:
        raise ConfigError("points", "zero-length polyline", "points spanning a length > 0")
    s = np.concatenate([[0.0], np.cumsum(seg) / total])
    s[-1] = 1.0
    return s


def _check_points(points_m: np.ndarray, name: str) -> np.ndarray:
    pts = np.asarray(points_m, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 2 or not np.all(np.isfinite(pts)):
        raise ConfigError(name, f"array of shape {pts.shape}", "a finite (N, 3) array, N >= 2")
    return pts


def _unit(v: np.ndarray | None, name: str) -> np.ndarray | None:
    if v is None:
        return None
    t = np.asarray(v, dtype=float)
    n = float(np.linalg.norm(t)) if t.shape == (3,) else 0.0
    if not (math.isfinite(n) and n > 0):
        raise ConfigError(name, v, "a non-zero finite 3-vector or None")
    return t / n


def fit_cubic_bezier(
    points_m: np.ndarray,
    s: np.ndarray | None = None,
    *,
    start_tangent: np.ndarray | None = None,
    end_tangent: np.ndarray | None = None,
) -> CubicBezier:
    """Least-squares cubic through the path's ends (eq. 11, corrected).

    Args:
        points_m: Path samples X, (N, 3), N >= 2. C0 = X[0] and C3 = X[-1].
        s: Parameters of the samples, (N,), in [0, 1]; None = chord length.
        start_tangent: If given, C1 = C0 + α·t̂ with α >= α_min (the tangent direction at
            s = 0 is fixed and only its magnitude is fitted); None = C1 free.
        end_tangent: Likewise C2 = C3 − β·t̂ with β >= α_min.

    The unknowns are solved as offsets from the straight-line control points
    (C0 + (C3 − C0)/3, C0 + 2(C3 − C0)/3, magnitude |C3 − C0|/3): with two or more distinct
    interior parameters the solution is the unique ``S2⁺(X − S1[C0; C3])``; with fewer
    (rank-deficient S2) the minimum-norm offset is taken, so the curve leans to the chord
    instead of to the frame origin. α_min = 1e-3·|C3 − C0| keeps fixed tangents forward.
    The bounded problem is solved exactly by enumerating the active sets of α and β.

    Returns:
        The fitted curve. Exact (to rounding) when the samples lie on a cubic with the
        given parameters.
    """
    pts = _check_points(points_m, "points_m")
    if s is None:
        ss = chord_length_parameters(pts)
    else:
        ss = np.asarray(s, dtype=float)
        if ss.shape != (len(pts),) or not np.all(np.isfinite(ss)):
            raise ConfigError("s", f"array of shape {ss.shape}", f"a finite ({len(pts)},) array")
        if np.any(ss < 0.0) or np.any(ss > 1.0):
            raise ConfigError("s", "values outside [0, 1]", "parameters in [0, 1]")
    t0 = _unit(start_tangent, "start_tangent")
    t1 = _unit(end_tangent, "end_tangent")
    c0, c3 = pts[0], pts[-1]
    chord = c3 - c0
    chord_len = float(np.linalg.norm(chord))
    u = 1.0 - ss
    s1 = np.stack([u**3, ss**3], axis=1)
    s2 = np.stack([3 * ss * u**2, 3 * ss**2 * u], axis=1)
    base1 = c0 + chord / 3.0
    base2 = c0 + 2.0 * chord / 3.0
    # Residual that the unknown offsets must explain, (N, 3).
    if t0 is not None:
        base1 = c0 + t0 * chord_len / 3.0
    if t1 is not None:
        base2 = c3 - t1 * chord_len / 3.0
    resid = pts - s1 @ np.stack([c0, c3]) - np.outer(s2[:, 0], base1) - np.outer(s2[:, 1], base2)
    # Columns of the (3N, k) design matrix; vec() is row-major over (N, 3).
    cols: list[np.ndarray] = []
    if t0 is None:
        cols += [np.outer(s2[:, 0], e).ravel() for e in np.eye(3)]
    else:
        cols.append(np.outer(s2[:, 0], t0).ravel())
    if t1 is None:
        cols += [np.outer(s2[:, 1], e).ravel() for e in np.eye(3)]
    else:
        cols.append(np.outer(s2[:, 1], -t1).ravel())
    a_mat = np.stack(cols, axis=1)
    b_vec = resid.ravel()
    # Bounded magnitudes: index of α (and β) in z, and its lower bound as an offset.
    bounds: list[tuple[int, float]] = []
    alpha_min = 1e-3 * chord_len
    if t0 is not None:
        bounds.append((0, alpha_min - chord_len / 3.0))
    if t1 is not None:
        bounds.append((a_mat.shape[1] - 1, alpha_min - chord_len / 3.0))
    z = _bounded_lstsq(a_mat, b_vec, bounds)
    k = 0
    if t0 is None:
        c1 = base1 + z[0:3]
        k = 3
    else:
        c1 = base1 + z[0] * t0
        k = 1
    c2 = base2 + z[k : k + 3] if t1 is None else base2 - z[k] * t1
    return CubicBezier(np.stack([c0, c1, c2, c3]))


def _bounded_lstsq(a: np.ndarray, b: np.ndarray, bounds: list[tuple[int, float]]) -> np.ndarray:
    """min |A z − b|² s.t. z[i] >= lo for (i, lo) in bounds (at most two), by active sets."""
    best: np.ndarray | None = None
    best_cost = math.inf
    n = a.shape[1]
    for active in itertools.product((False, True), repeat=len(bounds)):
        z = np.zeros(n)
        fixed = [bounds[j] for j in range(len(bounds)) if active[j]]
        free = [i for i in range(n) if i not in {f[0] for f in fixed}]
        rhs = b.copy()
        for i, lo in fixed:
            z[i] = lo
            rhs -= a[:, i] * lo
        if free:
            z[free] = np.linalg.lstsq(a[:, free], rhs, rcond=None)[0]
        if any(z[i] < lo - 1e-12 * (1.0 + abs(lo)) for i, lo in bounds):
            continue
        cost = float(np.sum((a @ z - b) ** 2))
        if best is None or cost < best_cost:
            best, best_cost = z, cost
    if best is None:  # pragma: no cover - the all-active set is always feasible
        raise PlanningError("bounded Bézier fit found no feasible set", np.zeros(3), 0)
    return best


@dataclass(frozen=True)
class PiecewiseBezier:
    """Cubic pieces joined end to start with a common tangent direction (C¹ in arc length).

    The global parameter u runs over [0, n]: piece i covers [i, i + 1] with local s = u − i,
    so derivatives with respect to u are those of the piece. Arc length is tabulated with
    8-point Gauss–Legendre quadrature on 32 intervals per piece; the inverse map is solved by
    safeguarded Newton iteration to rounding error.

    Attributes:
        pieces: The cubic pieces, in order.
    """

    pieces: tuple[CubicBezier, ...]
    _cp: np.ndarray = field(init=False, repr=False, compare=False)
    _pcoef: np.ndarray = field(init=False, repr=False, compare=False)
    _s_knots: np.ndarray = field(init=False, repr=False, compare=False)
    _kappa_max: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        pieces = tuple(self.pieces)
        if not pieces or not all(isinstance(p, CubicBezier) for p in pieces):
            raise ConfigError("PiecewiseBezier.pieces", self.pieces, "a non-empty CubicBezier list")
        object.__setattr__(self, "pieces", pieces)
        cp = np.stack([p.control_points for p in pieces])
        scale = max(1.0, float(np.max(np.abs(cp))))
        for i in range(len(pieces) - 1):
            gap = float(np.linalg.norm(pieces[i].end_m - pieces[i + 1].start_m))
            if gap > 1e-9 * scale:
                raise ConfigError(
                    f"PiecewiseBezier.pieces[{i + 1}]", f"gap {gap:.3e} m", "C0 joints"
                )
            cos = float(pieces[i].end_direction() @ pieces[i + 1].start_direction())
            if cos < 1.0 - 1e-9:
                raise ConfigError(
                    f"PiecewiseBezier.pieces[{i + 1}]",
                    f"tangent turn {math.degrees(math.acos(max(-1.0, cos))):.3g} deg",
                    "pieces with a common tangent direction at each joint",
                )
        object.__setattr__(self, "_cp", cp)
        object.__setattr__(self, "_pcoef", np.stack([p.power_coefficients() for p in pieces]))
        m = _ARC_INTERVALS_PER_PIECE
        n_int = len(pieces) * m
        lo = np.arange(n_int) / m
        lengths = self._gl_integral(np.arange(n_int) // m, lo, lo + 1.0 / m)
        object.__setattr__(self, "_s_knots", np.concatenate([[0.0], np.cumsum(lengths)]))
        u = np.linspace(0.0, len(pieces), len(pieces) * _CURVATURE_SAMPLES_PER_PIECE + 1)
        kappa = self.curvature_1_m(u)
        object.__setattr__(self, "_kappa_max", float(np.max(kappa)))

    # -- parameter space -------------------------------------------------------------------
    @property
    def n_pieces(self) -> int:
        """Number of cubic pieces."""
        return len(self.pieces)

    @property
    def joints_m(self) -> np.ndarray:
        """(n + 1, 3): start, the joints between pieces, end."""
        return np.concatenate([self._cp[:, 0], self._cp[-1:, 3]])

    def _split(self, u: float | np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        uu, scalar = _as_s(u)
        idx = np.clip(np.floor(uu), 0, self.n_pieces - 1).astype(int)
        return idx, np.clip(uu - idx, 0.0, 1.0), scalar

    def _eval(self, idx: np.ndarray, s: np.ndarray, order: int) -> np.ndarray:
        cp = self._cp[idx]  # (K, 4, 3)
        r = 1.0 - s
        if order == 0:
            basis = np.stack([r**3, 3 * s * r**2, 3 * s**2 * r, s**3], axis=1)
            return np.einsum("kj,kjd->kd", basis, cp)
        if order == 1:
            basis = np.stack([3 * r**2, 6 * s * r, 3 * s**2], axis=1)
            return np.einsum("kj,kjd->kd", basis, np.diff(cp, axis=1))
        basis = np.stack([6 * r, 6 * s], axis=1)
        return np.einsum("kj,kjd->kd", basis, np.diff(cp, n=2, axis=1))

    def _scalar(self, u: float) -> tuple[np.ndarray, float]:
        i = min(max(math.floor(u), 0), self.n_pieces - 1)
        return self._pcoef[i], min(max(u - i, 0.0), 1.0)

    def eval(self, u: float | np.ndarray) -> np.ndarray:
        """Point at global parameter u ∈ [0, n]: (3,) or (K, 3)."""
        if np.ndim(u) == 0:
            i = min(max(math.floor(u), 0), self.n_pieces - 1)
            s = min(max(float(u) - i, 0.0), 1.0)
            r = 1.0 - s
            c = self._cp[i]
            return (r**3) * c[0] + (3 * s * r * r) * c[1] + (3 * s * s * r) * c[2] + (s**3) * c[3]
        idx, s, scalar = self._split(u)
        out = self._eval(idx, s, 0)
        return out[0] if scalar else out

    def derivative(self, u: float | np.ndarray) -> np.ndarray:
        """dB/du: (3,) or (K, 3). At an integer u the later piece is used."""
        idx, s, scalar = self._split(u)
        out = self._eval(idx, s, 1)
        return out[0] if scalar else out

    def second_derivative(self, u: float | np.ndarray) -> np.ndarray:
        """d²B/du²: (3,) or (K, 3)."""
        idx, s, scalar = self._split(u)
        out = self._eval(idx, s, 2)
        return out[0] if scalar else out

    def unit_tangent(self, u: float | np.ndarray) -> np.ndarray:
        """Unit tangent dB/ds_arc: (3,) or (K, 3); one-sided limit where dB/du vanishes."""
        if np.ndim(u) == 0:
            a, s = self._scalar(float(u))
            d = a[1] + s * (2.0 * a[2] + 3.0 * s * a[3])
            n = math.sqrt(float(d @ d))
            if n > 1e-12 * max(1.0, self.length_m):
                return d / n
        idx, s, scalar = self._split(u)
        d = self._eval(idx, s, 1)
        n = np.linalg.norm(d, axis=1)
        small = n <= 1e-12 * max(1.0, self.length_m)
        out = d / np.where(small, 1.0, n)[:, None]
        for k in np.flatnonzero(small):
            piece = self.pieces[idx[k]]
            out[k] = piece.end_direction() if s[k] > 0.5 else piece.start_direction()
        return out[0] if scalar else out

    def curvature_1_m(self, u: float | np.ndarray) -> np.ndarray:
        """Curvature |B' × B''| / |B'|³, 1/m; 0 where the curve is locally straight."""
        idx, s, scalar = self._split(u)
        d1 = self._eval(idx, s, 1)
        d2 = self._eval(idx, s, 2)
        cross = np.linalg.norm(np.cross(d1, d2), axis=1)
        speed = np.linalg.norm(d1, axis=1)
        scale = max(1.0, float(np.max(np.abs(self._cp))))
        ok = speed > 1e-9 * scale
        out = np.zeros_like(speed)
        out[ok] = cross[ok] / speed[ok] ** 3
        return float(out[0]) if scalar else out

    @property
    def max_curvature_1_m(self) -> float:
        """Largest curvature over a grid of 1000 samples per piece, 1/m."""
        return self._kappa_max

    def sample(self, per_piece: int = 50) -> np.ndarray:
        """Dense points for plots and checks, (n·per_piece + 1, 3)."""
        return self.eval(np.linspace(0.0, self.n_pieces, self.n_pieces * per_piece + 1))

    # -- arc length --------------------------------------------------------------------------
    def _gl_integral(self, idx: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """∫_a^b |dB/du| du inside piece idx (local parameters a, b relative to the piece)."""
        half = 0.5 * (b - a)
        mid = 0.5 * (b + a)
        nodes = mid[:, None] + half[:, None] * _GL_X[None, :]  # (K, 8) global u
        k = len(a)
        local = nodes - idx[:, None]
        d = self._eval(np.repeat(idx, 8), np.clip(local.ravel(), 0.0, 1.0), 1)
        speed = np.linalg.norm(d, axis=1).reshape(k, 8)
        return half * (speed @ _GL_W)

    @property
    def length_m(self) -> float:
        """Total arc length, m."""
        return float(self._s_knots[-1])

    def _interval(self, u: np.ndarray) -> np.ndarray:
        m = _ARC_INTERVALS_PER_PIECE
        return np.clip(np.floor(u * m), 0, self.n_pieces * m - 1).astype(int)

    def _arc_in(self, k: np.ndarray, u: np.ndarray) -> np.ndarray:
        m = _ARC_INTERVALS_PER_PIECE
        return self._s_knots[k] + self._gl_integral(k // m, k / m, u)

    def arc_length_m(self, u: float | np.ndarray) -> np.ndarray | float:
        """Arc length from the start to global parameter u, m."""
        uu, scalar = _as_s(u)
        uu = np.clip(uu, 0.0, self.n_pieces)
        out = self._arc_in(self._interval(uu), uu)
        return float(out[0]) if scalar else out

    def param_at_arc_length(self, s_m: float | np.ndarray) -> np.ndarray | float:
        """Global parameter u where the arc length equals s_m (clamped to [0, L])."""
        if np.ndim(s_m) == 0:
            return self._param_scalar(float(s_m))
        ss, scalar = _as_s(s_m)
        ss = np.clip(ss, 0.0, self.length_m)
        m = _ARC_INTERVALS_PER_PIECE
        k = np.clip(np.searchsorted(self._s_knots, ss, side="right") - 1, 0, len(self._s_knots) - 2)
        lo = k / m
        hi = (k + 1) / m
        ds = self._s_knots[k + 1] - self._s_knots[k]
        frac = np.where(ds > 0, (ss - self._s_knots[k]) / np.where(ds > 0, ds, 1.0), 0.0)
        u = lo + np.clip(frac, 0.0, 1.0) / m
        tol = 1e-13 * max(1.0, self.length_m)
        for _ in range(50):
            f = self._arc_in(k, u) - ss
            if np.all(np.abs(f) <= tol):
                break
            hi = np.where(f > 0, u, hi)
            lo = np.where(f < 0, u, lo)
            piece = k // m
            s_loc = np.clip(u - piece, 0.0, 1.0)
            speed = np.linalg.norm(self._eval(piece, s_loc, 1), axis=1)
            with np.errstate(divide="ignore", invalid="ignore"):
                step = np.where(speed > 0, u - f / speed, np.nan)
            bad = ~((step > lo) & (step < hi))
            u = np.where(np.abs(f) <= tol, u, np.where(bad, 0.5 * (lo + hi), step))
        return float(u[0]) if scalar else u

    def _param_scalar(self, s_m: float) -> float:
        """Scalar version of :meth:`param_at_arc_length` (the control loop's hot path)."""
        m = _ARC_INTERVALS_PER_PIECE
        s_m = min(max(s_m, 0.0), self.length_m)
        knots = self._s_knots
        k = min(max(int(np.searchsorted(knots, s_m, side="right")) - 1, 0), len(knots) - 2)
        piece = k // m
        a = self._pcoef[piece]
        d0, d1, d2 = a[1], 2.0 * a[2], 3.0 * a[3]  # B'(x) = d0 + d1 x + d2 x²
        x0 = (k - piece * m) / m
        lo, hi = x0, x0 + 1.0 / m
        ds = knots[k + 1] - knots[k]
        x = lo + ((s_m - knots[k]) / ds if ds > 0 else 0.0) / m
        tol = 1e-13 * max(1.0, self.length_m)
        for _ in range(50):
            half = 0.5 * (x - x0)
            nodes = (x0 + half * (_GL_X + 1.0))[:, None]
            d = d0 + nodes * (d1 + nodes * d2)
            f = knots[k] + half * float(np.sqrt(np.einsum("ij,ij->i", d, d)) @ _GL_W) - s_m
            if abs(f) <= tol:
                break
            if f > 0:
                hi = x
            else:
                lo = x
            dv = d0 + x * (d1 + x * d2)
            speed = math.sqrt(float(dv @ dv))
            step = x - f / speed if speed > 0 else math.nan
            x = step if lo < step < hi else 0.5 * (lo + hi)
        return piece + x


def _local_tangent(path: np.ndarray, arc: np.ndarray, j: int, half_window_m: float) -> np.ndarray:
    """Direction of the raw path at sample j: chord over ±half_window_m of arc length."""
    lo = int(np.searchsorted(arc, arc[j] - half_window_m, side="right")) - 1
    hi = int(np.searchsorted(arc, arc[j] + half_window_m, side="left"))
    lo = min(max(lo, 0), j - 1)
    hi = max(min(hi, len(path) - 1), j + 1)
    d = path[hi] - path[lo]
    return d / np.linalg.norm(d)


def _required_distance(
    obstacles: Sequence[StaticObstacle], clearance_m: float | np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    clearance = np.broadcast_to(np.asarray(clearance_m, dtype=float), (len(obstacles),))
    if np.any(~np.isfinite(clearance)) or np.any(clearance < 0):
        raise ConfigError("clearance_m", clearance_m, "finite numbers >= 0, scalar or (M,)")
    centers = np.array([ob.center_m for ob in obstacles], dtype=float).reshape(-1, 3)
    body = np.array([ob.radius_m for ob in obstacles], dtype=float)
    return centers, body + clearance


def curve_clearance_m(curve: PiecewiseBezier, obstacles: Sequence[StaticObstacle]) -> np.ndarray:
    """Exact minimum surface distance (|B − c| − radius_m) of the curve to each obstacle, (M,)."""
    out = np.full(len(obstacles), np.inf)
    for j, ob in enumerate(obstacles):
        for piece in curve.pieces:
            out[j] = min(out[j], piece.closest(ob.center_m)[0] - ob.radius_m)
    return out


def smooth_path(
    path_m: np.ndarray,
    obstacles: Sequence[StaticObstacle],
    clearance_m: float | np.ndarray,
    *,
    max_depth: int = 8,
    min_points: int = 4,
) -> PiecewiseBezier:
    """Smooth a planned path into C¹-joined cubic pieces that keep clear of every obstacle.

    A piece is clear when its exact distance to each obstacle centre is at least
    ``radius_m + clearance_m`` (a surface clearance; for point obstacles, the distance to the
    centre). One cubic is fitted to the whole path (chord length); a piece that is not clear
    is split at the raw sample nearest (in parameter) to its worst point. The joint is that
    raw sample and its tangent is the raw path's local direction (chord over ±5 % of the
    shorter side's length); both neighbours are refitted with that tangent fixed and only its
    magnitudes free, so joints share position and tangent direction.

    Args:
        path_m: Raw path, (N, 3), N >= 2, e.g. from :func:`controller.planning.apf.plan_apf`.
        obstacles: Static obstacles.
        clearance_m: Required surface clearance, m, scalar or per obstacle (M,).
        max_depth: Splitting depth limit (at most 2**max_depth pieces).
        min_points: Fewest raw samples in a piece (>= 3).

    Raises:
        PlanningError: The raw path itself violates the clearance, or pieces are still not
            clear at the depth limit / with too few samples; ``position_m`` is the worst
            point, ``iteration`` the depth.
    """
    pts = _check_points(path_m, "path_m")
    keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-12])
    keep[-1] = True
    pts = pts[keep]
    if len(pts) >= 3 and np.linalg.norm(pts[-1] - pts[-2]) <= 1e-12:
        pts = np.delete(pts, -2, axis=0)
    if min_points < 3:
        raise ConfigError("min_points", min_points, "an integer >= 3")
    centers, required = _required_distance(obstacles, clearance_m)
    if len(centers):
        dist = np.linalg.norm(pts[:, None, :] - centers[None], axis=2) - required[None]
        i, j = np.unravel_index(int(np.argmin(dist)), dist.shape)
        if dist[i, j] < 0:
            raise PlanningError(
                f"raw path point {np.round(pts[i], 4).tolist()} is {dist[i, j] + required[j]:.4f}"
                f" m from obstacle {j}'s centre, needs {required[j]:.4f} m: lower clearance_m or"
                " raise ApfParams.v_rep_m3_s",
                pts[i],
                0,
            )
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])

    def worst(piece: CubicBezier) -> tuple[float, float, int]:
        margin, s_worst, j_worst = math.inf, 0.0, -1
        for j in range(len(centers)):
            d, s = piece.closest(centers[j])
            if d - required[j] < margin:
                margin, s_worst, j_worst = d - required[j], s, j
        return margin, s_worst, j_worst

    def fit(i0: int, i1: int, t0: np.ndarray | None, t1: np.ndarray | None, depth: int):
        seg_pts = pts[i0 : i1 + 1]
        piece = fit_cubic_bezier(seg_pts, start_tangent=t0, end_tangent=t1)
        margin, s_worst, j_worst = worst(piece)
        if margin >= 0:
            return [piece]
        where = piece.eval(s_worst)
        if depth >= max_depth or i1 - i0 + 1 < 2 * min_points - 1:
            raise PlanningError(
                f"Bézier piece over raw samples {i0}..{i1} passes {margin + required[j_worst]:.4f}"
                f" m from obstacle {j_worst}'s centre at {np.round(where, 4).tolist()}, needs "
                f"{required[j_worst]:.4f} m (depth {depth}, max_depth {max_depth})",
                where,
                depth,
            )
        s_loc = (arc[i0 : i1 + 1] - arc[i0]) / (arc[i1] - arc[i0])
        j = i0 + int(np.argmin(np.abs(s_loc - s_worst)))
        j = min(max(j, i0 + min_points - 1), i1 - min_points + 1)
        half = 0.05 * min(arc[j] - arc[i0], arc[i1] - arc[j])
        tj = _local_tangent(pts, arc, j, half)
        return fit(i0, j, t0, tj, depth + 1) + fit(j, i1, tj, t1, depth + 1)

    return PiecewiseBezier(tuple(fit(0, len(pts) - 1, None, None, 0)))
