"""The DLS law's compiled kernels against their numpy/Eigen references (controller.laws.dls,
tasks.ee_tracking, tasks.repulsion, RobotModel): same results to 1e-12 on random and
adversarial inputs (the law as a whole against its reference path: tests/test_laws_dls.py)."""

from __future__ import annotations

import math

import eigenpy
import numpy as np
import pinocchio as pin
import pytest

from controller.laws.dls import damped_inverse
from controller.laws.dls_kernels import DlsBuffers, kernels
from tasks.ee_tracking import pose_error
from tasks.geometry import RegionDistances, region_distances
from tasks.obstacles import ObstacleSet
from tasks.repulsion import RepulsionParams, closest_repulsion

TOL = 1e-12
EPS, LAM = 0.04, 0.04
ROBOTS = ("ur5", "iiwa14")


@pytest.fixture(scope="module")
def kn():
    return kernels()


@pytest.fixture(params=ROBOTS)
def robot(request, robot_factory):
    return robot_factory(request.param, None)


def _random_q(robot, rng):
    lo, hi = robot.q_min_rad, robot.q_max_rad
    return rng.uniform(np.maximum(lo, -3.0), np.minimum(hi, 3.0))


def _random_jacobian(rng, m, n, sigmas):
    U, _ = np.linalg.qr(rng.normal(size=(m, m)))
    V, _ = np.linalg.qr(rng.normal(size=(n, n)))
    S = np.zeros((m, n))
    S[np.arange(m), np.arange(m)] = sigmas
    return U @ S @ V.T


# --------------------------------------------------------------------------- Jacobians


def test_tool_and_region_point_jacobians_equal_the_robot_model(kn, robot) -> None:
    rng = np.random.default_rng(3)
    buf = DlsBuffers(robot)
    a_out, p_out = np.empty((6, robot.nq)), np.empty((3, robot.nq))
    for _ in range(20):
        robot.update(_random_q(robot, rng))
        kn.tool_jacobian(buf.Jw, buf.p_tool, buf.support[0], a_out)
        np.testing.assert_allclose(a_out, robot.tool_jacobian(), rtol=0, atol=TOL)
        a, b = robot.region_segments()
        for k in range(len(robot.region_names)):
            for t in (0.0, 1.0, float(rng.uniform())):  # both ends and inside
                p = a[k] + (b[k] - a[k]) * t
                kn.point_jacobian(buf.Jw, p, buf.support[1 + k], p_out)
                want = robot.region_point_jacobian(k, t)
                np.testing.assert_allclose(p_out, want, rtol=0, atol=TOL)


# --------------------------------------------------------------------------- log map


def _rotations_near_pi(rng):
    """Rotations by π and within 1e-12..1e-3 of π, about axis-aligned and random axes."""
    axes = [np.eye(3)[i] for i in range(3)] + [rng.normal(size=3) for _ in range(4)]
    axes.append(np.array([1.0, 1.0, 1.0]))
    out = []
    for axis in axes:
        axis = axis / np.linalg.norm(axis)
        for angle in (math.pi, math.pi - 1e-12, math.pi - 1e-7, math.pi - 1e-3):
            out.append(pin.exp3(axis * angle))
            out.append(pin.exp3(-axis * angle))
    out += [np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])]
    return out


def _rotations_near_identity(rng):
    out = [np.eye(3)]
    for angle in (1e-14, 1e-9, 1e-6, 6e-6, 1e-5, 1e-3):
        out.append(pin.exp3(angle * rng.normal(size=3) / math.sqrt(3)))
    return out


def test_log3_equals_pinocchio_at_zero_pi_and_everywhere(kn) -> None:
    rng = np.random.default_rng(4)
    cases = _rotations_near_pi(rng) + _rotations_near_identity(rng)
    cases += [pin.exp3(rng.normal(size=3)) for _ in range(200)]
    out, scratch = np.empty(3), np.empty((3, 3))
    for R in cases:
        kn.log3(np.ascontiguousarray(R), scratch, out)
        np.testing.assert_allclose(out, pin.log3(R), rtol=0, atol=TOL)
    # Products of rotations (orthonormal to rounding only; log3 renormalises first). Near
    # θ = π the formula θ/sin θ amplifies the last bits of the trace: measured on one such
    # product (θ = π − 0.018) the kernel is 1.3e-13 from an 80-bit evaluation of the same
    # formulas and pinocchio 8.8e-13, so the tolerance grows as 0.05 / sin θ there.
    for _ in range(300):
        R = pin.exp3(rng.normal(size=3)) @ pin.exp3(rng.normal(size=3))
        want = pin.log3(R)
        kn.log3(np.ascontiguousarray(R), scratch, out)
        tol = TOL * max(1.0, 0.05 / abs(math.sin(np.linalg.norm(want))))
        np.testing.assert_allclose(out, want, rtol=0, atol=tol)


def test_pose_error_equals_tasks_ee_tracking(kn) -> None:
    rng = np.random.default_rng(5)
    out, scratch = np.empty(6), np.empty((2, 3, 3))
    for _ in range(200):
        T = np.eye(4)
        T[:3, :3] = pin.exp3(rng.normal(size=3))
        T[:3, 3] = rng.normal(size=3)
        p_d = rng.normal(size=3)
        # desired rotations: random, the current one (e = 0) and very close to it
        for R_d in (
            pin.exp3(rng.normal(size=3)),
            T[:3, :3],
            pin.exp3(1e-9 * np.ones(3)) @ T[:3, :3],
        ):
            p, R = T[:3, 3].copy(), np.asfortranarray(T[:3, :3])
            kn.pose_error(p, R, p_d, np.ascontiguousarray(R_d), scratch, out)
            np.testing.assert_allclose(out, pose_error(T, p_d, R_d), rtol=0, atol=TOL)


# --------------------------------------------------------------------------- DLS inverse


def _eigen_min(A):
    return float(eigenpy.SelfAdjointEigenSolver(A).eigenvalues()[0])


def _jacobians(rng):
    """(name, J): random, near and at singular, rank-deficient, zero, at σ_min = ε."""
    out = []
    for m, n in ((6, 6), (6, 7), (3, 6), (3, 7)):
        for _ in range(10):
            out.append(("random", rng.normal(size=(m, n))))
        top = rng.uniform(0.3, 1.5, m - 1)
        for sigma in (2 * EPS, EPS, 0.03, 1e-3, 1e-6, 1e-9, 0.0):
            out.append((f"sigma={sigma}", _random_jacobian(rng, m, n, np.append(top, sigma))))
        J = rng.normal(size=(m, n))
        J[-1] = J[0]  # two equal rows
        out.append(("equal rows", J))
        out.append(("zero", np.zeros((m, n))))
        J = np.zeros((m, n))
        J[:, 0] = rng.normal(size=m)  # rank one (a point moved by one joint only)
        out.append(("rank one", J))
    return out


def test_smallest_eigenvalue_equals_eigen(kn) -> None:
    rng = np.random.default_rng(6)
    W = np.empty((6, 6))
    for name, J in _jacobians(rng):
        A = J @ J.T
        m = A.shape[0]
        scale = max(1.0, float(np.abs(A).max()))
        want = _eigen_min(A)
        # tridiagonal QL for the 6 x 6, Jacobi for the 3 x 3 and as the QL's fallback
        got = kn.min_eigenvalue(A, W[:m, :m], np.empty(6), np.empty(6))
        assert abs(got - want) <= TOL * scale, name
        assert abs(kn.min_eigenvalue_jacobi(A, W[:m, :m]) - want) <= TOL * scale, name


@pytest.mark.parametrize("need_sigma", [True, False])
def test_damped_inverse_equals_the_eigen_reference(kn, need_sigma) -> None:
    rng = np.random.default_rng(7)
    A, W = np.empty((6, 6)), np.empty((6, 6))
    for name, J in _jacobians(rng):
        m, n = J.shape
        out_t = np.empty((m, n))  # the kernel writes J*ᵀ
        V = np.empty((2, 6))
        lam_sq, sigma = kn.damped_inverse(J, EPS, LAM, A[:m, :m], W[:m, :m], V, out_t, need_sigma)
        out = out_t.T
        ref = damped_inverse(J, EPS, LAM)
        # relative to the inverse's size (a random normal J can have entries of J* ~ 10)
        scale = max(1.0, float(np.abs(ref.matrix).max()))
        np.testing.assert_allclose(out, ref.matrix, rtol=0, atol=TOL * scale, err_msg=name)
        assert abs(lam_sq - ref.lambda_sq) <= TOL, name
        if need_sigma:
            # σ_min is the square root of an eigenvalue of JJᵀ: compare σ² (at σ → 0 the root
            # of a rounding-level eigenvalue differs by up to √ulp; λ² stays within 1e-12)
            assert abs(sigma * sigma - ref.sigma_min**2) <= TOL, name
            if ref.sigma_min > 1e-3:
                assert abs(sigma - ref.sigma_min) <= TOL, name
        elif ref.lambda_sq == 0.0 and ref.sigma_min > EPS * (1 + 1e-9):
            assert math.isnan(sigma), name  # the shortcut: σ_min > ε proved by Cholesky


# --------------------------------------------------------------------------- repulsion


def _pick_reference(distances, obstacles, params):
    rep = closest_repulsion(distances, obstacles, lambda k, t: np.zeros((3, 1)), params)
    return rep


def _check_pick(kn, distances, n3, obstacles, params):
    best, s, r = kn.repulsion_pick(
        distances.dist_m, n3, obstacles.velocity_m_s,
        params.r0_m, params.t_react_s, params.r_max_m, params.d_crit_m,
    )  # fmt: skip
    rep = _pick_reference(distances, obstacles, params)
    if rep is None:
        assert s >= 1.0
        return None
    assert s < 1.0
    m_count = distances.dist_m.shape[1]
    assert divmod(best, m_count) == (rep.region, rep.obstacle)
    a_v = 1.0 if s <= 0.0 else 0.5 * (1.0 + math.cos(math.pi * s))
    assert a_v == rep.activation
    assert r == rep.r_eff_m
    return rep


def test_repulsion_pick_equals_closest_repulsion_on_random_scenes(kn, robot) -> None:
    rng = np.random.default_rng(8)
    params = RepulsionParams()
    active = 0
    for _ in range(60):
        robot.update(_random_q(robot, rng))
        a, b = robot.region_segments()
        m = int(rng.integers(1, 6))
        centres = a[rng.integers(len(a), size=m)] + rng.normal(0, 0.15, (m, 3))
        obstacles = ObstacleSet.from_points(
            centres, velocity_m_s=rng.normal(0, 0.6, (m, 3)), radius_m=rng.uniform(0, 0.1, m)
        )
        d = region_distances(a, b, robot.region_radius_m, obstacles)
        n3 = np.ascontiguousarray(d.normal.transpose(2, 0, 1))
        active += _check_pick(kn, d, n3, obstacles, params) is not None
    assert active > 20  # not vacuous


def _exact_scene(dist, normal, velocity):
    """RegionDistances with given (K, M) distances and (K, M, 3) normals."""
    dist = np.asarray(dist, dtype=float)
    k, m = dist.shape
    d = RegionDistances(dist, np.zeros((k, m)), np.zeros((k, m, 3)), np.asarray(normal, float))
    obstacles = ObstacleSet.from_points(np.ones((m, 3)), velocity_m_s=velocity)
    return d, np.ascontiguousarray(d.normal.transpose(2, 0, 1)), obstacles


def test_repulsion_pick_at_the_thresholds_and_on_ties(kn) -> None:
    params = RepulsionParams()  # d_crit 0.06, r0 0.15, r_max 0.30, T 0.3
    up = np.array([0.0, 0.0, 1.0])
    still = np.zeros((1, 3))
    for d_value, expect_active in (
        (params.d_crit_m, True),  # exactly at d_crit: full activation
        (params.r0_m, False),  # exactly at r_eff of a still obstacle: inactive
        (np.nextafter(params.r0_m, 0.0), True),
        (params.r_max_m, False),
        (-0.01, True),  # penetration
    ):
        d, n3, obs = _exact_scene([[d_value]], [[up]], still)
        rep = _check_pick(kn, d, n3, obs, params)
        assert (rep is not None) == expect_active, d_value
    # an approaching obstacle exactly at its grown radius r0 + T v: inactive; just inside: not
    v = 0.2
    r_eff = min(params.r0_m + params.t_react_s * v, params.r_max_m)
    d, n3, obs = _exact_scene([[r_eff]], [[up]], -v * up[None])  # n . v = -v: receding
    assert _check_pick(kn, d, n3, obs, params) is None
    d, n3, obs = _exact_scene([[r_eff]], [[-up]], -v * up[None])  # approaching
    assert _check_pick(kn, d, n3, obs, params) is None
    d, n3, obs = _exact_scene([[r_eff - 1e-9]], [[-up]], -v * up[None])
    assert _check_pick(kn, d, n3, obs, params) is not None
    # ties: several pairs at full activation go to the least distance, equal ones to the first
    normals = np.broadcast_to(up, (3, 2, 3))
    for dist in ([[0.01, 0.0], [0.0, 0.02], [0.05, 0.0]], [[0.03, 0.03], [0.03, 0.03], [0.2, 0.2]]):
        d, n3, obs = _exact_scene(dist, normals, np.zeros((2, 3)))
        rep = _check_pick(kn, d, n3, obs, params)
        assert (rep.region, rep.obstacle) == np.unravel_index(np.argmin(dist), (3, 2))
    # partial activations: the least s wins, a faster obstacle further away included
    normals = np.array([[up, -up]])
    d, n3, obs = _exact_scene([[0.1, 0.12]], normals, np.array([[0.0, 0.0, 0.0], [0, 0, -0.5]]))
    rep = _check_pick(kn, d, n3, obs, params)
    assert rep.obstacle == 1


def test_repulsion_pick_on_coincident_points_and_zero_length_segments(kn) -> None:
    params = RepulsionParams()
    a = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.5], [0.2, 0.0, 0.0]])
    b = np.array([[0.0, 0.0, 0.4], [0.0, 0.0, 0.5], [0.2, 0.0, 0.0]])  # one capsule, two points
    centres = np.array([[0.0, 0.0, 0.2], [0.0, 0.0, 0.5], [0.2, 0.0, 0.0], [0.3, 0.1, 0.0]])
    obstacles = ObstacleSet.from_points(centres, velocity_m_s=np.full((4, 3), 0.3), radius_m=0.05)
    d = region_distances(a, b, 0.04, obstacles)
    n3 = np.ascontiguousarray(d.normal.transpose(2, 0, 1))
    assert _check_pick(kn, d, n3, obstacles, params) is not None
