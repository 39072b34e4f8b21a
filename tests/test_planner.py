"""Potential-field planner (controller/planner.py) and its figure (controller/planner_plot.py)."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from controller.errors import ConfigError, PlanningError
from controller.planning.apf import (
    ApfParams,
    StaticObstacle,
    apf_velocity_m_s,
    plan_apf,
    static_obstacles,
)
from controller.planning.reference import plan
from controller.report.planner_plot import plot_plan

START = np.array([0.4, -0.45, 0.3])
GOAL = np.array([0.4, 0.45, 0.3])
# Fig. 4: two obstacles between start and goal, slightly off the straight line.
FIG4 = (
    StaticObstacle(np.array([0.42, -0.15, 0.3]), 0.12),
    StaticObstacle(np.array([0.37, 0.15, 0.32]), 0.12),
)


def _min_center_distance(points: np.ndarray, obstacles) -> np.ndarray:
    centers = np.array([ob.center_m for ob in obstacles])
    return np.linalg.norm(points[:, None, :] - centers[None], axis=2).min(axis=0)


def test_attraction_is_saturated_and_continuous_at_r_goal():
    p = ApfParams()
    goal = np.zeros(3)
    far = apf_velocity_m_s(np.array([1.0, 2.0, -0.5]), goal, (), p)
    assert np.linalg.norm(far) == pytest.approx(p.v_att_m_s, rel=1e-12)
    direction = np.array([0.6, 0.0, 0.8])
    out = apf_velocity_m_s(direction * (p.r_goal_m + 1e-9), goal, (), p)
    inside = apf_velocity_m_s(direction * (p.r_goal_m - 1e-9), goal, (), p)
    assert np.linalg.norm(out - inside) < 1e-6
    half = apf_velocity_m_s(direction * 0.5 * p.r_goal_m, goal, (), p)
    np.testing.assert_allclose(half, -direction * 0.5 * p.v_att_m_s, atol=1e-15)


def test_repulsion_matches_eq2_inside_and_vanishes_outside():
    p = ApfParams()
    goal = np.array([5.0, 0.0, 0.0])
    ob = StaticObstacle(np.array([0.0, 0.0, 0.0]), 0.2)
    x = np.array([0.03, 0.08, -0.05])
    d = np.linalg.norm(x)
    rep = apf_velocity_m_s(x, goal, [ob], p) - apf_velocity_m_s(x, goal, [], p)
    np.testing.assert_allclose(rep, p.v_rep_m3_s / d * (1 / d - 1 / 0.2) * x / d, rtol=1e-12)
    outside = np.array([0.0, 0.21, 0.0])
    np.testing.assert_array_equal(
        apf_velocity_m_s(outside, goal, [ob], p), apf_velocity_m_s(outside, goal, [], p)
    )
    # With a body radius the surface distance and surface influence distance are used.
    body = StaticObstacle(np.zeros(3), 0.25, radius_m=0.05)
    rep_body = apf_velocity_m_s(x, goal, [body], p) - apf_velocity_m_s(x, goal, [], p)
    ds = d - 0.05
    np.testing.assert_allclose(rep_body, p.v_rep_m3_s / ds * (1 / ds - 1 / 0.2) * x / d, rtol=1e-12)


def test_free_space_path_is_straight_and_ends_exactly_at_goal():
    p = ApfParams()
    start, goal = np.array([0.1, 0.2, 0.3]), np.array([-0.4, 0.5, 0.6])
    path = plan_apf(start, goal, (), p)
    np.testing.assert_array_equal(path[0], start)
    np.testing.assert_array_equal(path[-1], goal)
    u = (goal - start) / np.linalg.norm(goal - start)
    off_line = np.linalg.norm(np.cross(path - start, u), axis=1)
    assert off_line.max() < 1e-12
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    assert steps.max() <= p.v_att_m_s * p.dt_s * (1 + 1e-9)
    assert np.all(np.diff(np.linalg.norm(path - goal, axis=1)) < 0)


def test_fig4_two_obstacles_reaches_goal_with_clearance_fast():
    clearance_m = 0.05
    t0 = time.perf_counter()
    result = plan(START, GOAL, FIG4, clearance_m=clearance_m)
    elapsed = time.perf_counter() - t0
    assert elapsed < 1.0
    raw = result.raw_path
    np.testing.assert_array_equal(raw[-1], GOAL)
    # The straight line would violate the clearance of both obstacles; the path goes around.
    line = np.linspace(START, GOAL, 200)
    assert np.all(_min_center_distance(line, FIG4) < clearance_m)
    assert np.all(_min_center_distance(raw, FIG4) >= clearance_m)
    dense = result.curve.sample(2000)
    assert np.all(_min_center_distance(dense, FIG4) >= clearance_m)
    np.testing.assert_allclose(result.curve.eval(float(result.curve.n_pieces)), GOAL, atol=1e-12)


def test_collinear_start_obstacle_goal_is_a_stall_near_the_obstacle():
    p = ApfParams()
    r = 0.2
    ob = StaticObstacle(np.array([0.5, 0.0, 0.0]), r)
    with pytest.raises(PlanningError, match="stalled") as info:
        plan_apf(np.zeros(3), np.array([1.0, 0.0, 0.0]), [ob], p)
    err = info.value
    # Equilibrium on the line: (v_rep/d)(1/d - 1/r) = v_att  ->  quadratic in 1/d.
    a = p.v_att_m_s / p.v_rep_m3_s
    inv_d = (1 / r + math.sqrt(1 / r**2 + 4 * a)) / 2
    d_eq = 1 / inv_d
    assert err.position_m.shape == (3,)
    assert abs(err.position_m[1]) < 1e-12 and abs(err.position_m[2]) < 1e-12
    assert err.position_m[0] < 0.5
    assert abs((0.5 - err.position_m[0]) - d_eq) < 5e-3
    assert 0 < err.iteration < p.max_iter
    assert str(np.round(err.position_m, 4)[0]) in str(err)


def test_goal_inside_an_influence_region_is_reported_not_returned_short():
    ob = StaticObstacle(np.array([0.0, 0.1, 0.0]), 0.2)
    with pytest.raises(PlanningError) as info:
        plan_apf(np.array([0.0, -0.6, 0.3]), np.zeros(3), [ob])
    assert np.linalg.norm(info.value.position_m) > ApfParams().tol_m


def test_iteration_cap_raises_with_position():
    p = ApfParams(max_iter=10)
    with pytest.raises(PlanningError, match="max_iter") as info:
        plan_apf(np.zeros(3), np.array([1.0, 0.0, 0.0]), (), p)
    assert info.value.iteration == 10
    np.testing.assert_allclose(info.value.position_m, [10 * p.v_att_m_s * p.dt_s, 0, 0])


def test_coarse_step_near_an_obstacle_is_reported_as_oscillation():
    # dt far above the repulsion's stability limit: the point bounces at the field's edge.
    p = ApfParams(dt_s=0.5, v_max_m_s=10.0, stall_window_s=5.0)
    ob = StaticObstacle(np.array([0.5, 0.0, 0.0]), 0.2)
    with pytest.raises(PlanningError, match="oscillating") as info:
        plan_apf(np.zeros(3), np.array([1.0, 0.0, 0.0]), [ob], p)
    assert np.linalg.norm(info.value.position_m - ob.center_m) < ob.influence_radius_m


def test_validation_names_the_field():
    with pytest.raises(ConfigError, match="dt_s"):
        ApfParams(dt_s=0.0)
    with pytest.raises(ConfigError, match="max_iter"):
        ApfParams(max_iter=0)
    with pytest.raises(ConfigError, match="influence_radius_m"):
        StaticObstacle(np.zeros(3), 0.1, radius_m=0.2)
    with pytest.raises(ConfigError, match="center_m"):
        StaticObstacle(np.zeros(2), 0.1)
    with pytest.raises(ValueError, match="start_m"):
        plan_apf(np.zeros(4), np.ones(3))
    obs = static_obstacles(np.array([[0, 0, 0], [1, 1, 1]]), [0.1, 0.2])
    assert [o.influence_radius_m for o in obs] == [0.1, 0.2]


def test_plot_plan_writes_a_png(tmp_path):
    result = plan(START, GOAL, FIG4, clearance_m=0.09)
    assert result.curve.n_pieces > 1
    out = plot_plan(result, FIG4, tmp_path / "fig" / "fig4.png", title="Fig. 4")
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(data) > 10_000
