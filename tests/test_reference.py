"""Time law and reference trajectories (controller/reference.py)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pinocchio as pin
import pytest

from controller.errors import ConfigError
from controller.planning.apf import StaticObstacle
from controller.planning.bezier import CubicBezier, PiecewiseBezier
from controller.planning.reference import (
    ConstantPoseReference,
    LinearReference,
    PathReference,
    TimeLaw,
    plan,
)

START = np.array([0.4, -0.45, 0.3])
GOAL = np.array([0.4, 0.45, 0.3])
FIG4 = (
    StaticObstacle(np.array([0.42, -0.15, 0.3]), 0.12),
    StaticObstacle(np.array([0.37, 0.15, 0.32]), 0.12),
)
R_GOAL = pin.exp3(np.array([0.3, -0.5, 0.9]))


def _positions(ref, h: float) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(0.0, ref.duration_s + h, h)
    return t, np.array([ref.sample(x).p_m for x in t])


def _check_limits(ref, v_max: float, a_max: float, h: float = 2e-3) -> tuple[float, float]:
    """Max speed and acceleration by finite differences over the whole motion."""
    _, p = _positions(ref, h)
    v_fd = np.linalg.norm(np.diff(p, axis=0), axis=1) / h
    a_fd = np.linalg.norm(p[2:] - 2 * p[1:-1] + p[:-2], axis=1) / h**2
    assert v_fd.max() <= v_max * (1 + 1e-6)
    assert a_fd.max() <= a_max * (1 + 1e-6)
    return float(v_fd.max()), float(a_fd.max())


def test_time_law_closed_forms():
    long = TimeLaw.fit(0.25, 0.5)  # unit distance: 2v²/a = 0.25 <= 1, has a cruise
    assert long.duration_s == pytest.approx(1 / 0.25 + 2 * 0.25 / 0.5, rel=1e-12)
    short = TimeLaw.fit(2.0, 0.5)  # 2v²/a = 16 > 1: no cruise, peak sqrt(a/2)
    assert short.t_cruise_s == 0.0
    assert short.duration_s == pytest.approx(math.sqrt(8 / 0.5), rel=1e-12)
    for law, rate_max, acc_max in ((long, 0.25, 0.5), (short, 2.0, 0.5)):
        t = np.linspace(0.0, law.duration_s, 20001)
        sig, rate, acc = np.array([law(x) for x in t]).T
        assert sig[0] == 0 and sig[-1] == 1 and rate[0] == 0 and rate[-1] == 0
        assert acc[0] == 0 and abs(acc[-1]) < 1e-12
        assert np.all(np.diff(sig) >= 0)
        assert rate.max() <= rate_max * (1 + 1e-12) and np.abs(acc).max() <= acc_max * (1 + 1e-12)
        h = t[1] - t[0]
        np.testing.assert_allclose(np.gradient(sig, h)[1:-1], rate[1:-1], atol=1e-6)
        np.testing.assert_allclose(np.gradient(rate, h)[1:-1], acc[1:-1], atol=1e-4)


def test_linear_reference_limits_duration_and_rest_to_rest():
    p0, p1 = np.array([0.1, 0.2, 0.3]), np.array([0.6, -0.3, 0.5])
    length = float(np.linalg.norm(p1 - p0))
    v_max, a_max = 0.25, 0.5
    ref = LinearReference(p0, p1, v_max, a_max, np.eye(3))
    assert ref.duration_s == pytest.approx(length / v_max + 2 * v_max / a_max, rel=1e-9)
    v_top, a_top = _check_limits(ref, v_max, a_max)
    assert v_top > 0.999 * v_max and a_top > 0.99 * a_max  # the limits are used, not just met
    for t in (-1.0, 0.0, ref.duration_s, ref.duration_s + 1.0):
        s = ref.sample(t)
        np.testing.assert_array_equal(s.v_m_s, np.zeros(3))
        np.testing.assert_array_equal(s.w_rad_s, np.zeros(3))
    np.testing.assert_array_equal(ref.sample(-1.0).p_m, p0)
    np.testing.assert_array_equal(ref.sample(ref.duration_s).p_m, p1)
    short = LinearReference(p0, p0 + np.array([0.02, 0, 0]), v_max, a_max, np.eye(3))
    assert short.duration_s == pytest.approx(math.sqrt(8 * 0.02 / a_max), rel=1e-9)
    _check_limits(short, v_max, a_max, h=5e-4)


@pytest.fixture(scope="module")
def fig4_plan():
    return plan(START, GOAL, FIG4, clearance_m=0.09, R_goal=R_GOAL)


def test_plan_reference_velocity_is_the_derivative_of_position(fig4_plan):
    ref = fig4_plan.reference
    assert fig4_plan.curve.n_pieces > 1
    h = 1e-6
    times = np.linspace(h, ref.duration_s - h, 97)
    # Include the instants at which the reference crosses the piece joints.
    t_grid, s_grid = _arc_of_time(ref, 4001)
    joints_s = [fig4_plan.curve.arc_length_m(float(k)) for k in range(1, ref.curve.n_pieces)]
    times = np.append(times, np.interp(joints_s, s_grid, t_grid))
    for t in times:
        s = ref.sample(t)
        fd = (ref.sample(t + h).p_m - ref.sample(t - h).p_m) / (2 * h)
        np.testing.assert_allclose(s.v_m_s, fd, atol=1e-7)
        R_fd = ref.sample(t + h).R @ ref.sample(t - h).R.T
        np.testing.assert_allclose(s.w_rad_s, pin.log3(R_fd) / (2 * h), atol=1e-7)


def _arc_of_time(ref, n: int) -> tuple[np.ndarray, np.ndarray]:
    t = np.linspace(0.0, ref.duration_s, n)
    return t, np.array([ref.time_law(x)[0] * ref.length_m for x in t])


def test_plan_reference_limits_start_and_end(fig4_plan):
    ref = fig4_plan.reference
    _check_limits(ref, 0.25, 0.5)
    first, last = ref.sample(0.0), ref.sample(ref.duration_s)
    np.testing.assert_array_equal(first.p_m, START)
    np.testing.assert_array_equal(last.p_m, GOAL)
    np.testing.assert_array_equal(first.R, np.eye(3))
    np.testing.assert_allclose(last.R, R_GOAL, atol=1e-12)
    assert np.linalg.norm(first.v_m_s) == 0 and np.linalg.norm(last.v_m_s) == 0
    speeds = [np.linalg.norm(ref.sample(t).v_m_s) for t in np.linspace(0, ref.duration_s, 500)]
    w = [np.linalg.norm(ref.sample(t).w_rad_s) for t in np.linspace(0, ref.duration_s, 500)]
    assert max(speeds) <= 0.25 * (1 + 1e-6)
    assert max(w) <= ref.w_max_rad_s * (1 + 1e-9)
    # Orientation moves about one fixed axis with the same timing as the path.
    t = 0.37 * ref.duration_s
    sigma = ref.time_law(t)[0]
    np.testing.assert_allclose(pin.log3(ref.sample(t).R), sigma * pin.log3(R_GOAL), atol=1e-12)
    np.testing.assert_allclose(
        fig4_plan.curve.arc_length_m(fig4_plan.curve.param_at_arc_length(sigma * ref.length_m)),
        sigma * ref.length_m,
        atol=1e-12,
    )


def test_tight_bend_lowers_the_speed_to_respect_total_acceleration():
    cp = np.array([[0, 0, 0], [0.2, 0, 0], [0.2, 0.2, 0], [0, 0.2, 0]], dtype=float)
    curve = PiecewiseBezier((CubicBezier(cp),))
    v_max, a_max = 2.0, 0.5
    ref = PathReference(curve, v_max, a_max, np.eye(3))
    v_top, a_top = _check_limits(ref, v_max, a_max)
    kappa = curve.max_curvature_1_m
    assert v_top <= math.sqrt(a_max / (math.sqrt(2) * kappa)) * (1 + 1e-6)
    assert a_top > 0.5 * a_max


def test_pure_rotation_respects_angular_limits():
    p = np.array([0.3, 0.0, 0.4])
    ref = LinearReference(p, p, 0.25, 0.5, np.eye(3), R_GOAL, w_max_rad_s=0.5, dw_max_rad_s2=1.0)
    angle = np.linalg.norm(pin.log3(R_GOAL))
    assert ref.duration_s == pytest.approx(TimeLaw.fit(0.5 / angle, 1.0 / angle).duration_s)
    h = 1e-3
    t = np.arange(0.0, ref.duration_s, h)
    R = [ref.sample(x).R for x in t]
    w_fd = np.array([np.linalg.norm(pin.log3(b @ a.T)) / h for a, b in itertools.pairwise(R)])
    assert w_fd.max() <= 0.5 * (1 + 1e-6)
    np.testing.assert_array_equal(ref.sample(t[len(t) // 2]).p_m, p)
    np.testing.assert_array_equal(ref.sample(t[len(t) // 2]).v_m_s, np.zeros(3))
    np.testing.assert_allclose(ref.sample(ref.duration_s).R, R_GOAL, atol=1e-12)


def test_constant_pose_and_validation():
    R = pin.exp3(np.array([0.1, 0.2, 0.3]))
    hold = ConstantPoseReference(np.array([0.1, 0.2, 0.3]), R)
    s = hold.sample(12.0)
    np.testing.assert_array_equal(s.p_m, [0.1, 0.2, 0.3])
    np.testing.assert_array_equal(s.R, R)
    np.testing.assert_array_equal(s.v_m_s, np.zeros(3))
    assert hold.duration_s == 0.0
    with pytest.raises(ConfigError, match="R"):
        ConstantPoseReference(np.zeros(3), 2 * np.eye(3))
    with pytest.raises(ConfigError, match="R_start"):
        LinearReference(np.zeros(3), np.ones(3), 0.25, 0.5, -np.eye(3))
    with pytest.raises(ConfigError, match="v_max_m_s"):
        LinearReference(np.zeros(3), np.ones(3), 0.0, 0.5, np.eye(3))


def test_the_compiled_sample_is_the_numpy_sample(fig4_plan):
    """PathReference.sample's one kernel call (param_at_arc_length, eval, unit_tangent)
    against the curve's numpy methods: the plan's piecewise curve, a tight bend, a
    straight line and a curve with a cusp (where the tangent vanishes)."""
    rng = np.random.default_rng(3)
    cusp = np.array([[0.0, 0, 0], [0.2, 0, 0], [0.2, 0, 0], [0.2, 0.2, 0]])
    refs = [fig4_plan.reference, PathReference(CubicBezier(cusp), 0.2, 1.0, np.eye(3))]
    refs.append(LinearReference(np.zeros(3), np.array([0.3, 0.1, 0.0]), 0.1, 0.5, np.eye(3)))
    for ref in refs:
        curve = ref.curve
        times = [*rng.uniform(0.0, ref.duration_s, 200), 0.0, ref.duration_s * 0.5]
        for t in times:
            sigma, rate, _ = ref.time_law(float(t))
            got = ref.sample(t)
            if sigma >= 1.0:
                continue
            u = curve.param_at_arc_length(sigma * ref.length_m)
            assert abs(ref._sample_out[0] - u) <= 1e-12
            np.testing.assert_allclose(got.p_m, curve.eval(u), rtol=0, atol=1e-12)
            want_v = curve.unit_tangent(u) * (ref.length_m * rate)
            np.testing.assert_allclose(got.v_m_s, want_v, rtol=0, atol=1e-12)
