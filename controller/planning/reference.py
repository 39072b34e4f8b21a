"""Reference trajectories x_e(t), ẋ_e(t) for the tool (docs/architecture.md §4, time law).

A :class:`PathReference` moves along a smoothed curve by arc length with a smooth speed
profile (:class:`TimeLaw`) and, with the same timing, slerps the orientation from
``R_start`` to ``R_goal``. :func:`plan` runs the whole off-line pipeline: potential-field
path, Bézier smoothing with clearance, time law.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from controller.errors import ConfigError
from controller.planning.apf import ApfParams, StaticObstacle, plan_apf
from controller.planning.bezier import (
    _ARC_INTERVALS_PER_PIECE,
    _GL_W,
    _GL_X,
    CubicBezier,
    PiecewiseBezier,
    smooth_path,
)
from controller.planning.kernels import kernels as _path_kernels
from tasks.reference_sample import ReferenceSample


def _check_rotation(R: np.ndarray, name: str) -> np.ndarray:
    m = np.asarray(R, dtype=float)
    if (
        m.shape != (3, 3)
        or not np.all(np.isfinite(m))
        or not np.allclose(m.T @ m, np.eye(3), atol=1e-6)
        or np.linalg.det(m) < 0
    ):
        raise ConfigError(name, R, "a (3, 3) rotation matrix (orthonormal, det +1)")
    return m.copy()


def _check_point(p: np.ndarray, name: str) -> np.ndarray:
    v = np.asarray(p, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ConfigError(name, p, "3 finite numbers")
    return v.copy()


def _check_positive(value: float, name: str) -> float:
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
        raise ConfigError(name, value, "a finite number > 0")
    return float(value)


@dataclass(frozen=True)
class TimeLaw:
    """Rest-to-rest progress σ(t) from 0 to 1 with sinusoidal acceleration ramps.

    Accelerate for ``t_ramp_s`` with σ̈ = (σ̇_peak/t_ramp)(1 − cos 2πτ), τ = t/t_ramp (so σ̈
    starts and ends at 0 and peaks at 2σ̇_peak/t_ramp), cruise at σ̇_peak for ``t_cruise_s``,
    decelerate symmetrically. Velocity and acceleration are continuous, jerk is bounded.

    Attributes:
        rate_peak_1_s: Cruise rate σ̇_peak, 1/s.
        t_ramp_s: Duration of each ramp, s.
        t_cruise_s: Duration of the cruise, s (0 on short moves).
        duration_s: 2·t_ramp_s + t_cruise_s, s.
    """

    rate_peak_1_s: float
    t_ramp_s: float
    t_cruise_s: float
    duration_s: float

    @classmethod
    def fit(cls, rate_max_1_s: float, accel_max_1_s2: float) -> TimeLaw:
        """Fastest law with σ̇ <= rate_max and |σ̈| <= accel_max (either may be inf)."""
        if math.isinf(rate_max_1_s) and math.isinf(accel_max_1_s2):
            return cls(0.0, 0.0, 0.0, 0.0)
        # Each ramp covers σ̇_peak²/a of progress and lasts 2σ̇_peak/a.
        rate = rate_max_1_s
        if math.isinf(accel_max_1_s2):
            raise ConfigError("accel_max_1_s2", accel_max_1_s2, "a finite limit")
        if rate**2 / accel_max_1_s2 > 0.5:
            rate = math.sqrt(0.5 * accel_max_1_s2)
        t_ramp = 2.0 * rate / accel_max_1_s2
        t_cruise = max(0.0, (1.0 - 2.0 * rate**2 / accel_max_1_s2) / rate)
        return cls(rate, t_ramp, t_cruise, 2.0 * t_ramp + t_cruise)

    def _ramp(self, t: float) -> tuple[float, float, float]:
        tau = t / self.t_ramp_s
        two_pi_tau = 2.0 * math.pi * tau
        v = self.rate_peak_1_s
        sigma = v * self.t_ramp_s * (0.5 * tau**2 + (math.cos(two_pi_tau) - 1.0) / (4 * math.pi**2))
        rate = v * (tau - math.sin(two_pi_tau) / (2.0 * math.pi))
        acc = v / self.t_ramp_s * (1.0 - math.cos(two_pi_tau))
        return sigma, rate, acc

    def __call__(self, t_s: float) -> tuple[float, float, float]:
        """(σ, σ̇, σ̈) at t_s, clamped to [0, duration_s] (rates 0 outside)."""
        if self.duration_s <= 0.0:
            return 1.0, 0.0, 0.0
        if t_s <= 0.0:
            return 0.0, 0.0, 0.0
        if t_s >= self.duration_s:
            return 1.0, 0.0, 0.0
        if t_s < self.t_ramp_s:
            return self._ramp(t_s)
        if t_s <= self.t_ramp_s + self.t_cruise_s:
            sigma_ramp = 0.5 * self.rate_peak_1_s * self.t_ramp_s
            return sigma_ramp + self.rate_peak_1_s * (t_s - self.t_ramp_s), self.rate_peak_1_s, 0.0
        sigma, rate, acc = self._ramp(self.duration_s - t_s)
        return 1.0 - sigma, rate, -acc


class PathReference:
    """Move along a curve by arc length, rest to rest; hold or slerp the orientation.

    The progress σ(t) of :class:`TimeLaw` drives both the arc length ``s = L·σ`` and the
    rotation ``R(t) = R_start·Exp(σ·log(R_startᵀ R_goal))``. Limits: the tangential speed is
    at most ``v_max_m_s``; the total Cartesian acceleration ``sqrt(s̈² + κ²ṡ⁴)`` is at most
    ``a_max_m_s2`` with κ the curve's largest curvature (the cruise speed is lowered to
    ``sqrt(a_max/(√2·κ))`` when the bend needs it and the tangential acceleration gets the
    rest of the budget); the angular speed and acceleration are at most ``w_max_rad_s`` and
    ``dw_max_rad_s2``.

    Args:
        curve: The path, a :class:`PiecewiseBezier` (or one :class:`CubicBezier`).
        v_max_m_s: Cartesian speed limit, m/s.
        a_max_m_s2: Cartesian acceleration limit, m/s².
        R_start: Orientation at t = 0, (3, 3).
        R_goal: Orientation at the end, (3, 3); None holds ``R_start``.
        w_max_rad_s: Angular speed limit, rad/s (default 1.0).
        dw_max_rad_s2: Angular acceleration limit, rad/s² (default 2.0).
    """

    def __init__(
        self,
        curve: PiecewiseBezier | CubicBezier,
        v_max_m_s: float,
        a_max_m_s2: float,
        R_start: np.ndarray,
        R_goal: np.ndarray | None = None,
        *,
        w_max_rad_s: float = 1.0,
        dw_max_rad_s2: float = 2.0,
    ) -> None:
        if isinstance(curve, CubicBezier):
            curve = PiecewiseBezier((curve,))
        if not isinstance(curve, PiecewiseBezier):
            raise ConfigError("curve", curve, "a PiecewiseBezier or CubicBezier")
        self.curve = curve
        self.v_max_m_s = _check_positive(v_max_m_s, "v_max_m_s")
        self.a_max_m_s2 = _check_positive(a_max_m_s2, "a_max_m_s2")
        self.w_max_rad_s = _check_positive(w_max_rad_s, "w_max_rad_s")
        self.dw_max_rad_s2 = _check_positive(dw_max_rad_s2, "dw_max_rad_s2")
        self.R_start = _check_rotation(R_start, "R_start")
        self.R_goal = self.R_start.copy() if R_goal is None else _check_rotation(R_goal, "R_goal")
        self._phi_body = pin.log3(self.R_start.T @ self.R_goal)
        self._w_unit_world = self.R_start @ self._phi_body  # w = this · σ̇
        self.length_m = curve.length_m
        self.angle_rad = float(np.linalg.norm(self._phi_body))
        kappa = curve.max_curvature_1_m
        v_lim = self.v_max_m_s
        if kappa * v_lim**2 > self.a_max_m_s2 / math.sqrt(2.0):
            v_lim = math.sqrt(self.a_max_m_s2 / (math.sqrt(2.0) * kappa))
        a_tan = math.sqrt(max(self.a_max_m_s2**2 - (kappa * v_lim**2) ** 2, 0.0))
        rate, accel = math.inf, math.inf
        if self.length_m > 0:
            rate, accel = v_lim / self.length_m, a_tan / self.length_m
        if self.angle_rad > 0:
            rate = min(rate, self.w_max_rad_s / self.angle_rad)
            accel = min(accel, self.dw_max_rad_s2 / self.angle_rad)
        self.time_law = TimeLaw.fit(rate, accel)
        self.duration_s = self.time_law.duration_s
        self._sample_out = np.zeros(7)  # [u, p (3), unit tangent (3)] of the last sample
        self._tiny_m = 1e-12 * max(1.0, curve.length_m)  # unit_tangent's threshold
        self.p_start_m = curve.pieces[0].start_m.copy()
        self.p_goal_m = curve.pieces[-1].end_m.copy()

    def sample(self, t_s: float) -> ReferenceSample:
        """Pose and twist at t_s (clamped to [0, duration_s]; zero velocity outside)."""
        sigma, rate, _ = self.time_law(float(t_s))
        if sigma >= 1.0:
            return ReferenceSample(
                self.p_goal_m.copy(), self.R_goal.copy(), np.zeros(3), np.zeros(3)
            )
        curve = self.curve
        out = self._sample_out
        # One compiled call for param_at_arc_length, eval and unit_tangent (the same
        # arithmetic; controller.planning.kernels); the numpy methods where it declines.
        smooth = _path_kernels().path_sample(
            curve._s_knots, curve._pcoef, curve._cp, _GL_X, _GL_W, _ARC_INTERVALS_PER_PIECE,
            sigma * self.length_m, self.length_m, self._tiny_m, out,
        )  # fmt: skip
        p = out[1:4].copy()
        tangent = out[4:7].copy() if smooth else curve.unit_tangent(float(out[0]))
        v = tangent * (self.length_m * rate)
        R = self.R_start @ pin.exp3(sigma * self._phi_body)
        w = self._w_unit_world * rate
        return ReferenceSample(p, R, v, w)


class LinearReference(PathReference):
    """A :class:`PathReference` along the straight segment from p_start_m to p_goal_m."""

    def __init__(
        self,
        p_start_m: np.ndarray,
        p_goal_m: np.ndarray,
        v_max_m_s: float,
        a_max_m_s2: float,
        R: np.ndarray,
        R_goal: np.ndarray | None = None,
        *,
        w_max_rad_s: float = 1.0,
        dw_max_rad_s2: float = 2.0,
    ) -> None:
        p0 = _check_point(p_start_m, "p_start_m")
        p1 = _check_point(p_goal_m, "p_goal_m")
        d = p1 - p0
        line = CubicBezier(np.stack([p0, p0 + d / 3.0, p0 + 2.0 * d / 3.0, p1]))
        super().__init__(
            line,
            v_max_m_s,
            a_max_m_s2,
            R,
            R_goal,
            w_max_rad_s=w_max_rad_s,
            dw_max_rad_s2=dw_max_rad_s2,
        )


@dataclass(frozen=True)
class ConstantPoseReference:
    """Hold one pose: zero twist at every t.

    Attributes:
        p_m: Position, (3,), m.
        R: Orientation, (3, 3).
        duration_s: Nominal duration, s (default 0: the goal is reached at once).
    """

    p_m: np.ndarray
    R: np.ndarray
    duration_s: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "p_m", _check_point(self.p_m, "p_m"))
        object.__setattr__(self, "R", _check_rotation(self.R, "R"))
        if not (math.isfinite(self.duration_s) and self.duration_s >= 0):
            raise ConfigError("duration_s", self.duration_s, "a finite number >= 0")

    def sample(self, t_s: float) -> ReferenceSample:
        """The held pose, zero velocity."""
        return ReferenceSample(self.p_m.copy(), self.R.copy(), np.zeros(3), np.zeros(3))


@dataclass(frozen=True)
class Plan:
    """Result of the off-line pipeline.

    Attributes:
        raw_path: Potential-field path, (N, 3), m; ends exactly at the goal.
        curve: Its smoothed, clearance-checked version.
        reference: The timed reference along ``curve``.
    """

    raw_path: np.ndarray
    curve: PiecewiseBezier
    reference: PathReference


def plan(
    start_m: np.ndarray,
    goal_m: np.ndarray,
    obstacles: Sequence[StaticObstacle] = (),
    apf: ApfParams | None = None,
    clearance_m: float | np.ndarray = 0.05,
    v_max_m_s: float = 0.25,
    a_max_m_s2: float = 0.5,
    R_start: np.ndarray | None = None,
    R_goal: np.ndarray | None = None,
    *,
    w_max_rad_s: float = 1.0,
    dw_max_rad_s2: float = 2.0,
    max_depth: int = 8,
) -> Plan:
    """Plan start → goal around static obstacles: APF path, smoothing, time law.

    Args:
        start_m, goal_m: (3,) positions, base frame.
        obstacles: Static obstacles of the planner.
        apf: Potential-field parameters (default :class:`ApfParams`).
        clearance_m: Required surface clearance of the raw and smoothed paths, m (scalar or
            per obstacle; default 0.05).
        v_max_m_s, a_max_m_s2: Cartesian limits of the time law (defaults 0.25, 0.5).
        R_start: Tool orientation at the start (default identity).
        R_goal: Orientation at the goal; None holds ``R_start``.
        w_max_rad_s, dw_max_rad_s2: Angular limits of the time law.
        max_depth: Splitting depth limit of :func:`smooth_path`.

    Raises:
        PlanningError: From :func:`plan_apf` or :func:`smooth_path`.
    """
    raw = plan_apf(start_m, goal_m, obstacles, apf)
    R0 = np.eye(3) if R_start is None else R_start
    if float(np.linalg.norm(raw[-1] - raw[0])) == 0.0:
        line = CubicBezier(np.repeat(raw[:1], 4, axis=0))
        curve = PiecewiseBezier((line,))
    else:
        curve = smooth_path(raw, obstacles, clearance_m, max_depth=max_depth)
    ref = PathReference(
        curve,
        v_max_m_s,
        a_max_m_s2,
        R0,
        R_goal,
        w_max_rad_s=w_max_rad_s,
        dw_max_rad_s2=dw_max_rad_s2,
    )
    return Plan(raw, curve, ref)
