"""Repulsion: activation shape, influence radius, approach-speed sign, control point choice."""

import numpy as np
import pytest

from tasks.geometry import region_distances
from tasks.obstacles import ObstacleSet
from tasks.repulsion import (
    RepulsionParams,
    activation,
    approach_speed,
    closest_repulsion,
    influence_radius,
)

D_CRIT = 0.05
R_EFF = 0.25


def test_activation_endpoints_and_midpoint():
    d = np.array([-0.1, 0.0, D_CRIT, 0.5 * (D_CRIT + R_EFF), R_EFF, 0.3, 10.0])
    np.testing.assert_allclose(activation(d, D_CRIT, R_EFF), [1, 1, 1, 0.5, 0, 0, 0], atol=1e-15)


def test_activation_is_monotone_and_c1():
    d = np.linspace(-0.05, 0.35, 400_001)
    h = d[1] - d[0]
    a = activation(d, D_CRIT, R_EFF)
    slope = np.diff(a) / h
    assert (slope <= 1e-12).all()
    # C^1: the slope is continuous (no jump between neighbouring samples, including across
    # d_crit and r_eff, where it must vanish)
    peak = np.pi / (2 * (R_EFF - D_CRIT))
    assert np.abs(slope).max() == pytest.approx(peak, rel=1e-6)
    assert np.abs(np.diff(slope)).max() < 10 * peak * np.pi / (R_EFF - D_CRIT) * h
    for edge in (D_CRIT, R_EFF):
        for side in (-1.0, 1.0):
            eps = 1e-6
            x = edge + side * eps
            one_sided = activation(x + side * eps, D_CRIT, R_EFF) - activation(x, D_CRIT, R_EFF)
            assert abs(one_sided / eps) < 1e-3


def test_activation_accepts_per_pair_radii_and_rejects_bad_ones():
    a = activation(np.array([[0.1, 0.1]]), D_CRIT, np.array([[0.1, 0.3]]))
    assert a[0, 0] == pytest.approx(0.0, abs=1e-15)
    assert 0.0 < a[0, 1] < 1.0
    with pytest.raises(ValueError, match="r_eff_m"):
        activation(0.1, 0.2, 0.1)


def _one_region_scene(velocity):
    # region: segment on the x axis; obstacle above it at height 0.3 (surface distance 0.3)
    a = np.array([[0.0, 0.0, 0.0]])
    b = np.array([[1.0, 0.0, 0.0]])
    obstacles = ObstacleSet.from_points([[0.5, 0.0, 0.3]], velocity_m_s=velocity)
    return a, b, obstacles, region_distances(a, b, 0.0, obstacles)


def test_approach_speed_is_positive_when_the_distance_shrinks():
    rng = np.random.default_rng(0)
    for _ in range(10):
        v = rng.normal(size=3)
        a, b, obstacles, dist = _one_region_scene(v)
        step = 1e-7
        moved = ObstacleSet.from_points(obstacles.position_m + step * v)
        d_dot = (region_distances(a, b, 0.0, moved).dist_m - dist.dist_m) / step
        np.testing.assert_allclose(approach_speed(dist, obstacles), -d_dot, atol=1e-6)


def test_influence_radius_grows_with_approach_speed_only():
    params = RepulsionParams(r0_m=0.2, r_max_m=0.45, t_react_s=0.5)
    still = _one_region_scene([0.0, 0.0, 0.0])
    approaching = _one_region_scene([0.0, 0.0, -0.3])  # towards the axis: along +n
    receding = _one_region_scene([0.0, 0.0, 0.3])
    sideways = _one_region_scene([0.7, 0.0, 0.0])
    fast = _one_region_scene([0.0, 0.0, -5.0])
    radius = {
        name: influence_radius(s[3], s[2], params)[0, 0]
        for name, s in dict(
            still=still, approaching=approaching, receding=receding, sideways=sideways, fast=fast
        ).items()
    }
    assert radius["still"] == pytest.approx(0.2)
    assert radius["approaching"] == pytest.approx(0.2 + 0.5 * 0.3)
    assert radius["receding"] == pytest.approx(0.2)
    assert radius["sideways"] == pytest.approx(0.2)
    assert radius["fast"] == pytest.approx(0.45)


class _JacobianRecorder:
    def __init__(self, n=7):
        self.calls = []
        self.n = n

    def __call__(self, k, t):
        self.calls.append((k, t))
        return np.full((3, self.n), float(k) + t)


def _two_region_scene(obstacle_positions, velocities=None):
    a = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    b = np.array([[0.0, 0.0, 1.0], [0.5, 0.0, 1.0]])
    obstacles = ObstacleSet.from_points(obstacle_positions, velocity_m_s=velocities)
    return obstacles, region_distances(a, b, 0.05, obstacles)


def test_closest_repulsion_picks_the_closest_pair_and_pushes_along_the_normal():
    obstacles, dist = _two_region_scene([[0.25, 0.0, 1.2], [0.3, 0.0, 0.5], [2.0, 2.0, 2.0]])
    params = RepulsionParams(v_rep_m_s=0.4, r0_m=0.3, r_max_m=0.3, d_crit_m=0.05)
    jac = _JacobianRecorder()
    rep = closest_repulsion(dist, obstacles, jac, params)
    assert rep is not None
    k, j = dist.closest()
    assert (rep.region, rep.obstacle) == (k, j) == (1, 0)
    assert rep.t == pytest.approx(0.5)
    assert rep.dist_m == pytest.approx(0.15)
    expected_a = 0.5 * (1 + np.cos(np.pi * (0.15 - 0.05) / (0.3 - 0.05)))
    assert rep.activation == pytest.approx(expected_a)
    np.testing.assert_allclose(rep.normal, [0.0, 0.0, -1.0])
    np.testing.assert_allclose(rep.velocity_m_s, expected_a * 0.4 * np.array([0.0, 0.0, -1.0]))
    np.testing.assert_allclose(rep.p_robot_m, [0.25, 0.0, 1.0])
    assert len(jac.calls) == 1
    assert jac.calls[0] == (1, pytest.approx(0.5))
    np.testing.assert_array_equal(rep.jacobian, np.full((3, 7), 1.5))
    # soft task residual: zero when the point moves at x0_dot
    objective = rep.objective(weight=2.0)
    assert objective.n == 7
    dq = np.linalg.lstsq(rep.jacobian, rep.velocity_m_s, rcond=None)[0]
    assert objective.value(dq) == pytest.approx(
        4.0 * np.sum((rep.jacobian @ dq - rep.velocity_m_s) ** 2), abs=1e-12
    )


def test_full_activation_inside_the_critical_distance_and_none_outside():
    params = RepulsionParams(r0_m=0.3, r_max_m=0.3, d_crit_m=0.05)
    obstacles, dist = _two_region_scene([[0.25, 0.0, 1.06]])
    rep = closest_repulsion(dist, obstacles, _JacobianRecorder(), params)
    assert rep.activation == 1.0
    assert rep.dist_m == pytest.approx(0.01)
    far, dist_far = _two_region_scene([[3.0, 0.0, 0.0]])
    assert closest_repulsion(dist_far, far, _JacobianRecorder(), params) is None
    empty, dist_empty = _two_region_scene(np.zeros((0, 3)))
    assert closest_repulsion(dist_empty, empty, _JacobianRecorder(), params) is None


def test_a_fast_obstacle_with_a_larger_radius_can_outrank_a_closer_slow_one():
    params = RepulsionParams(r0_m=0.2, r_max_m=0.6, t_react_s=1.0, d_crit_m=0.05)
    # obstacle 0: slow, at surface distance 0.19 (barely inside r_0 = 0.2)
    # obstacle 1: approaching at 0.4 m/s, at 0.3 (inside its r_eff = 0.6)
    obstacles, dist = _two_region_scene(
        [[0.24, 0.0, 0.5], [-0.35, 0.0, 0.5]], velocities=[[0.0, 0.0, 0.0], [0.4, 0.0, 0.0]]
    )
    assert dist.closest()[1] == 0
    rep = closest_repulsion(dist, obstacles, _JacobianRecorder(), params)
    assert rep.obstacle == 1
    assert rep.r_eff_m == pytest.approx(0.6)


def test_params_validation():
    with pytest.raises(ValueError, match="r0_m"):
        RepulsionParams(r0_m=0.04, d_crit_m=0.05)
    with pytest.raises(ValueError, match="r_max_m"):
        RepulsionParams(r0_m=0.3, r_max_m=0.2)
    with pytest.raises(ValueError, match="v_rep_m_s"):
        RepulsionParams(v_rep_m_s=-1.0)
    with pytest.raises(ValueError, match="t_react_s"):
        RepulsionParams(t_react_s=-1.0)


@pytest.mark.parametrize("m", [3, 100])  # whole-array path and gathering path (> 1024 pairs)
def test_choice_matches_brute_force_most_activated_pair(m):
    rng = np.random.default_rng(m)
    params = RepulsionParams(r0_m=0.15, r_max_m=0.5, t_react_s=0.8, d_crit_m=0.03)
    for _ in range(30):
        a = rng.uniform(-0.5, 0.5, (14, 3))
        b = a + rng.uniform(-0.2, 0.2, (14, 3))
        obstacles = ObstacleSet.from_points(
            rng.uniform(-0.9, 0.9, (m, 3)), velocity_m_s=rng.normal(size=(m, 3)) * 0.5
        )
        dist = region_distances(a, b, 0.04, obstacles)
        r_eff = influence_radius(dist, obstacles, params)
        a_v = activation(dist.dist_m, params.d_crit_m, r_eff)
        rep = closest_repulsion(dist, obstacles, _JacobianRecorder(), params)
        given = closest_repulsion(dist, obstacles, _JacobianRecorder(), params, r_eff_m=r_eff)
        if a_v.max() == 0.0:
            assert rep is None and given is None
            continue
        top = np.where(a_v == a_v.max(), dist.dist_m, np.inf)
        k, j = np.unravel_index(np.argmin(top), top.shape)
        for result in (rep, given):
            assert (result.region, result.obstacle) == (k, j)
            assert result.activation == pytest.approx(a_v[k, j], abs=1e-12)
            assert result.r_eff_m == pytest.approx(r_eff[k, j])
            np.testing.assert_allclose(
                result.velocity_m_s, a_v[k, j] * params.v_rep_m_s * dist.normal[k, j]
            )


def test_cloud_influence_radius_matches_the_formula_where_it_can_matter():
    """A cloud: every pair its true radius clip(r_0 + T max(0, n·v), r_0, r_max) makes
    active gets that radius, and no other pair becomes active."""
    from tasks.geometry import region_distances
    from tasks.repulsion import RepulsionParams, influence_radius

    rng = np.random.default_rng(3)
    a = rng.uniform(-0.3, 0.3, (7, 3))
    b = a + rng.uniform(-0.2, 0.2, (7, 3))
    pts = rng.uniform(-0.6, 0.6, (400, 3))
    vel = np.zeros((400, 3))
    vel[::7] = rng.normal(0.0, 0.5, (len(vel[::7]), 3))  # a few moving points
    cloud = ObstacleSet(pts, vel, np.zeros(400))
    params = RepulsionParams()
    d = region_distances(a, b, np.full(7, 0.05), cloud)
    r = influence_radius(d, cloud, params)
    speed = np.einsum("kmi,mi->km", d.normal, vel)
    expected = np.clip(
        params.r0_m + params.t_react_s * np.maximum(speed, 0.0), params.r0_m, params.r_max_m
    )
    active = d.dist_m < expected
    assert active.sum() > 10
    np.testing.assert_allclose(r[active], expected[active], atol=1e-12)
    np.testing.assert_array_equal(d.dist_m < r, active)
    assert np.all(r >= params.r0_m) and np.all(r <= params.r_max_m)
