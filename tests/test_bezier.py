"""Cubic Bézier fit, piecewise curves and clearance splitting (controller/bezier.py)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from controller.errors import ConfigError, PlanningError
from controller.planning.apf import StaticObstacle, plan_apf
from controller.planning.bezier import (
    CubicBezier,
    PiecewiseBezier,
    chord_length_parameters,
    curve_clearance_m,
    fit_cubic_bezier,
    smooth_path,
)

RNG = np.random.default_rng(7)
START = np.array([0.4, -0.45, 0.3])
GOAL = np.array([0.4, 0.45, 0.3])
FIG4 = (
    StaticObstacle(np.array([0.42, -0.15, 0.3]), 0.12),
    StaticObstacle(np.array([0.37, 0.15, 0.32]), 0.12),
)


@pytest.fixture(scope="module")
def fig4_path() -> np.ndarray:
    return plan_apf(START, GOAL, FIG4)


def _de_casteljau(cp: np.ndarray, s: float) -> np.ndarray:
    pts = cp.copy()
    while len(pts) > 1:
        pts = (1 - s) * pts[:-1] + s * pts[1:]
    return pts[0]


def _center_distances(points: np.ndarray) -> np.ndarray:
    centers = np.array([ob.center_m for ob in FIG4])
    return np.linalg.norm(points[:, None, :] - centers[None], axis=2).min(axis=0)


def test_eval_and_derivatives_match_de_casteljau_and_finite_differences():
    curve = CubicBezier(RNG.normal(size=(4, 3)))
    s = np.linspace(0.0, 1.0, 11)
    brute = np.array([_de_casteljau(curve.control_points, x) for x in s])
    np.testing.assert_allclose(curve.eval(s), brute, atol=1e-14)
    np.testing.assert_allclose(curve.eval(0.3), _de_casteljau(curve.control_points, 0.3))
    h = 1e-6
    si = s[1:-1]
    fd1 = (curve.eval(si + h) - curve.eval(si - h)) / (2 * h)
    np.testing.assert_allclose(curve.derivative(si), fd1, atol=1e-8)
    fd2 = (curve.derivative(si + h) - curve.derivative(si - h)) / (2 * h)
    np.testing.assert_allclose(curve.second_derivative(si), fd2, atol=1e-7)
    a = curve.power_coefficients()
    np.testing.assert_allclose(curve.eval(s), np.vander(s, 4, increasing=True) @ a, atol=1e-14)


def test_fit_is_exact_on_cubic_data_at_its_parameters():
    truth = CubicBezier(RNG.normal(size=(4, 3)))
    s = np.sort(np.concatenate([[0.0, 1.0], RNG.uniform(size=30)]))
    fitted = fit_cubic_bezier(truth.eval(s), s)
    np.testing.assert_allclose(fitted.control_points, truth.control_points, atol=1e-12)


def test_straight_line_sampled_uniformly_is_reproduced_with_chord_length():
    p0, p1 = np.array([0.1, -0.2, 0.3]), np.array([0.7, 0.4, -0.1])
    s = np.linspace(0.0, 1.0, 25)
    points = p0 + s[:, None] * (p1 - p0)
    np.testing.assert_allclose(chord_length_parameters(points), s, atol=1e-15)
    fitted = fit_cubic_bezier(points)
    np.testing.assert_allclose(
        fitted.control_points, [p0, p0 + (p1 - p0) / 3, p0 + 2 * (p1 - p0) / 3, p1], atol=1e-14
    )
    np.testing.assert_allclose(fitted.eval(s), points, atol=1e-14)


def test_fit_matches_the_paper_formula_and_is_translation_equivariant():
    points = np.cumsum(RNG.normal(size=(20, 3)), axis=0)
    s = chord_length_parameters(points)
    s1 = np.stack([(1 - s) ** 3, s**3], axis=1)
    s2 = np.stack([3 * s * (1 - s) ** 2, 3 * s**2 * (1 - s)], axis=1)
    d2 = np.linalg.pinv(s2) @ (points - s1 @ points[[0, -1]])
    fitted = fit_cubic_bezier(points)
    np.testing.assert_allclose(fitted.control_points[1:3], d2, atol=1e-10)
    # Rank-deficient S2 (one interior sample): leans to the chord, not to the origin.
    three = np.array([[0.0, 0.0, 0.0], [0.5, 0.2, 0.0], [1.0, 0.0, 0.0]])
    shift = np.array([10.0, -3.0, 2.0])
    a = fit_cubic_bezier(three).control_points
    b = fit_cubic_bezier(three + shift).control_points
    np.testing.assert_allclose(b, a + shift, atol=1e-12)
    np.testing.assert_allclose(fit_cubic_bezier(three).eval(0.5), three[1], atol=1e-12)
    two = fit_cubic_bezier(three[[0, 2]] + shift).control_points
    np.testing.assert_allclose(two[1], shift + np.array([1 / 3, 0, 0]), atol=1e-12)


def test_fixed_tangents_keep_their_direction_and_stay_exact_when_consistent():
    truth = CubicBezier(RNG.normal(size=(4, 3)))
    s = np.linspace(0.0, 1.0, 40)
    t0 = truth.control_points[1] - truth.control_points[0]
    t1 = truth.control_points[3] - truth.control_points[2]
    fitted = fit_cubic_bezier(truth.eval(s), s, start_tangent=3 * t0, end_tangent=t1)
    np.testing.assert_allclose(fitted.control_points, truth.control_points, atol=1e-11)
    # A tangent that points backwards is held at the small positive bound, never reversed.
    points = truth.eval(s)
    back = fit_cubic_bezier(points, s, start_tangent=-t0)
    alpha = (back.control_points[1] - back.control_points[0]) @ (-t0 / np.linalg.norm(t0))
    chord = np.linalg.norm(points[-1] - points[0])
    assert alpha == pytest.approx(1e-3 * chord, rel=1e-9)
    np.testing.assert_allclose(back.start_direction(), -t0 / np.linalg.norm(t0), atol=1e-12)


def test_closest_point_is_exact_against_brute_force():
    curve = CubicBezier(RNG.normal(size=(4, 3)))
    dense = curve.eval(np.linspace(0.0, 1.0, 200_001))
    for point in RNG.normal(size=(10, 3)):
        d, s = curve.closest(point)
        brute = np.linalg.norm(dense - point, axis=1).min()
        assert d <= brute + 1e-12
        assert d >= brute - 1e-9
        assert np.linalg.norm(curve.eval(s) - point) == pytest.approx(d, abs=1e-14)


def test_curvature_of_a_parabola():
    # B(s) = (s, s², 0): curvature 2 / (1 + 4s²)^1.5.
    a = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 0]], dtype=float)
    cp = np.stack([a[0], a[0] + a[1] / 3, a[0] + 2 * a[1] / 3 + a[2] / 3, a.sum(axis=0)])
    curve = PiecewiseBezier((CubicBezier(cp),))
    s = np.linspace(0.0, 1.0, 7)
    np.testing.assert_allclose(curve.curvature_1_m(s), 2 / (1 + 4 * s**2) ** 1.5, rtol=1e-12)
    assert curve.max_curvature_1_m == pytest.approx(2.0, rel=1e-12)


def test_arc_length_and_its_inverse():
    curve = PiecewiseBezier((CubicBezier(RNG.normal(size=(4, 3))),))
    dense = curve.eval(np.linspace(0.0, 1.0, 400_001))
    polyline = np.linalg.norm(np.diff(dense, axis=0), axis=1).sum()
    assert curve.length_m == pytest.approx(polyline, rel=1e-9)
    s = np.linspace(0.0, curve.length_m, 37)
    u = curve.param_at_arc_length(s)
    np.testing.assert_allclose(curve.arc_length_m(u), s, atol=1e-12)
    assert all(
        curve.param_at_arc_length(x) == pytest.approx(y, abs=1e-12)
        for x, y in zip(s, u, strict=True)
    )
    # A straight line with clustered control points: length is the chord.
    p0, p1 = np.zeros(3), np.array([0.3, 0.4, 0.0])
    line = PiecewiseBezier((CubicBezier(np.stack([p0, p0, p0, p1])),))
    assert line.length_m == pytest.approx(0.5, rel=1e-13)
    assert np.linalg.norm(line.eval(line.param_at_arc_length(0.2)) - p0) == pytest.approx(0.2)


def test_piecewise_rejects_gaps_and_kinks():
    a = CubicBezier(np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]], dtype=float))
    gap = CubicBezier(np.array([[3, 0.1, 0], [4, 0, 0], [5, 0, 0], [6, 0, 0]], dtype=float))
    kink = CubicBezier(np.array([[3, 0, 0], [3, 1, 0], [3, 2, 0], [3, 3, 0]], dtype=float))
    with pytest.raises(ConfigError, match="gap"):
        PiecewiseBezier((a, gap))
    with pytest.raises(ConfigError, match="tangent"):
        PiecewiseBezier((a, kink))


def test_one_cubic_when_it_is_already_clear(fig4_path):
    curve = smooth_path(fig4_path, FIG4, 0.05)
    assert curve.n_pieces == 1
    assert np.all(curve_clearance_m(curve, FIG4) >= 0.05)


def test_splits_until_clear_with_c1_joints(fig4_path):
    clearance_m = 0.09
    single = fit_cubic_bezier(fig4_path)
    assert _center_distances(single.eval(np.linspace(0, 1, 2001))).min() < clearance_m
    curve = smooth_path(fig4_path, FIG4, clearance_m)
    assert curve.n_pieces >= 2
    exact = curve_clearance_m(curve, FIG4)
    dense = _center_distances(curve.sample(5000))
    assert np.all(exact >= clearance_m)
    assert np.all(dense >= clearance_m)
    np.testing.assert_allclose(dense, exact, atol=1e-6)
    np.testing.assert_array_equal(curve.joints_m[0], START)
    np.testing.assert_array_equal(curve.joints_m[-1], GOAL)
    for left, right in itertools.pairwise(curve.pieces):
        np.testing.assert_array_equal(left.end_m, right.start_m)
        # Joints lie on the raw path.
        assert np.min(np.linalg.norm(fig4_path - right.start_m, axis=1)) == 0.0
        d_left, d_right = left.derivative(1.0), right.derivative(0.0)
        cos = d_left @ d_right / np.linalg.norm(d_left) / np.linalg.norm(d_right)
        assert math.acos(min(cos, 1.0)) < 1e-7
    # The unit tangent is continuous across each joint.
    for k in range(1, curve.n_pieces):
        before = curve.unit_tangent(k - 1e-9)
        after = curve.unit_tangent(float(k))
        assert np.linalg.norm(before - after) < 1e-6


def test_raw_path_violating_the_clearance_is_refused(fig4_path):
    with pytest.raises(PlanningError, match="raw path") as info:
        smooth_path(fig4_path, FIG4, 0.11)
    assert _center_distances(info.value.position_m[None]).min() < 0.11


def test_depth_limit_raises_at_the_worst_point(fig4_path):
    with pytest.raises(PlanningError, match="depth") as info:
        smooth_path(fig4_path, FIG4, 0.09, max_depth=0)
    assert _center_distances(info.value.position_m[None]).min() < 0.09
    assert info.value.iteration == 0
