"""QP pieces: base result types, regularisation, orientation lock, velocity damper."""

import numpy as np
import pinocchio as pin
import pytest

from robots import load_robot
from tasks.base import Bounds, Constraint, Equality, LeastSquares, Objective, sum_objectives
from tasks.geometry import region_distances
from tasks.obstacles import ObstacleSet
from tasks.orientation_lock import orientation_lock
from tasks.regularization import (
    damping_objective,
    posture_objective,
    regularization_objective,
    smoothness_objective,
)
from tasks.velocity_damper import DamperParams, velocity_damper

N = 7


# --- base -------------------------------------------------------------------------------------


def test_least_squares_objective_matches_the_expanded_quadratic():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(4, N))
    b = rng.normal(size=4)
    objective = LeastSquares(A, b).objective()
    for _ in range(10):
        dq = rng.normal(size=N)
        assert objective.value(dq) == pytest.approx(np.sum((A @ dq - b) ** 2), rel=1e-12)


def test_objective_sum_scale_and_shapes():
    rng = np.random.default_rng(1)
    parts = [
        LeastSquares(rng.normal(size=(3, N)), rng.normal(size=3)).objective() for _ in range(3)
    ]
    total = sum_objectives(*parts)
    dq = rng.normal(size=N)
    assert total.value(dq) == pytest.approx(sum(p.value(dq) for p in parts))
    assert (parts[0] + parts[1]).value(dq) == pytest.approx(parts[0].value(dq) + parts[1].value(dq))
    assert parts[0].scaled(3.0).value(dq) == pytest.approx(3.0 * parts[0].value(dq))
    with pytest.raises(ValueError, match="at least one"):
        sum_objectives()
    with pytest.raises(ValueError, match="size"):
        sum_objectives(parts[0], damping_objective(N + 1, 0.1))
    with pytest.raises(ValueError, match=r"Objective\.H"):
        Objective(np.zeros((2, 3)), np.zeros(2))
    with pytest.raises(ValueError, match=r"Objective\.c"):
        Objective(np.zeros((2, 2)), np.zeros(3))


def test_constraint_equality_bounds_shapes_and_inversion():
    with pytest.raises(ValueError, match=r"Constraint\.h"):
        Constraint(np.zeros((2, N)), np.zeros(3))
    with pytest.raises(ValueError, match=r"Equality\.b"):
        Equality(np.zeros((3, N)), np.zeros(2))
    with pytest.raises(ValueError, match="lower > upper"):
        Bounds(np.ones(N), np.zeros(N))
    with pytest.raises(ValueError, match="NaN"):
        Bounds(np.full(N, np.nan), np.zeros(N))
    box = Bounds(-np.ones(N), np.ones(N))
    assert box.contains(np.zeros(N)) and not box.contains(np.full(N, 2.0))
    rows = Constraint(np.eye(2, N), np.array([1.0, -1.0]))
    np.testing.assert_allclose(rows.violation(np.zeros(N)), [0.0, 1.0])
    assert len(rows) == 2


# --- regularisation ---------------------------------------------------------------------------


def test_regularisation_objectives_match_their_definitions():
    rng = np.random.default_rng(2)
    q = rng.normal(size=N)
    q_home = rng.normal(size=N)
    dq_prev = rng.normal(size=N)
    weight = rng.uniform(0.1, 2.0, N)
    damping = damping_objective(N, 0.3)
    posture = posture_objective(q, q_home, k_p=2.0, weight=weight)
    smooth = smoothness_objective(dq_prev, weight=0.7)
    for _ in range(10):
        dq = rng.normal(size=N)
        assert damping.value(dq) == pytest.approx(0.09 * dq @ dq)
        assert posture.value(dq) == pytest.approx(np.sum((weight * (dq - 2.0 * (q_home - q))) ** 2))
        assert smooth.value(dq) == pytest.approx(0.49 * np.sum((dq - dq_prev) ** 2))
    # minimisers
    np.testing.assert_allclose(np.linalg.solve(posture.H, -posture.c), 2.0 * (q_home - q))
    np.testing.assert_allclose(np.linalg.solve(smooth.H, -smooth.c), dq_prev)


@pytest.mark.parametrize("per_joint", [False, True])
def test_combined_regularisation_equals_the_sum_of_its_parts(per_joint):
    rng = np.random.default_rng(5)
    q, q_home, dq_prev = rng.normal(size=(3, N))
    w_post = rng.uniform(0.1, 1.0, N) if per_joint else 0.3
    w_smooth = rng.uniform(0.1, 1.0, N) if per_joint else 0.2
    combined = regularization_objective(
        q, q_home, dq_prev, lam=0.05, k_p=1.5, posture_weight=w_post, smoothness_weight=w_smooth
    )
    parts = sum_objectives(
        damping_objective(N, 0.05),
        posture_objective(q, q_home, 1.5, w_post),
        smoothness_objective(dq_prev, w_smooth),
    )
    np.testing.assert_allclose(combined.H, parts.H, atol=1e-15)
    np.testing.assert_allclose(combined.c, parts.c, atol=1e-15)
    assert combined.const == pytest.approx(parts.const)
    with pytest.raises(ValueError, match="lam"):
        regularization_objective(q, q_home, dq_prev, lam=-1.0)


def test_regularisation_validation():
    with pytest.raises(ValueError, match="lam"):
        damping_objective(N, -1.0)
    with pytest.raises(ValueError, match="weight"):
        posture_objective(np.zeros(N), np.zeros(N), 1.0, weight=np.ones(3))
    with pytest.raises(ValueError, match="weight"):
        smoothness_objective(np.zeros(N), weight=-1.0)
    with pytest.raises(ValueError, match="q_home"):
        posture_objective(np.zeros(N), np.zeros(N - 1), 1.0)


# --- orientation lock -------------------------------------------------------------------------


def test_orientation_lock_rhs_and_closed_loop_convergence():
    rng = np.random.default_rng(3)
    J_o = rng.normal(size=(3, N))
    R = pin.exp3(rng.normal(size=3) * 0.5)
    R_d = pin.exp3(rng.normal(size=3) * 0.5)
    w_d = rng.normal(size=3)
    lock = orientation_lock(J_o, R, R_d, w_d, k_o=4.0)
    assert lock.A is J_o
    np.testing.assert_allclose(lock.b, w_d + 4.0 * pin.log3(R_d @ R.T))
    # integrate the angular velocity the lock demands (w_d = 0): R -> R_d
    dt = 1e-3
    for _ in range(1500):
        lock = orientation_lock(J_o, R, R_d, np.zeros(3), k_o=4.0)
        dq = np.linalg.lstsq(J_o, lock.b, rcond=None)[0]
        np.testing.assert_allclose(lock.residual(dq), 0.0, atol=1e-10)
        R = pin.exp3(J_o @ dq * dt) @ R
    assert np.linalg.norm(pin.log3(R_d @ R.T)) < 1e-2
    with pytest.raises(ValueError, match="J_o"):
        orientation_lock(np.zeros((6, N)), R, R_d, w_d, 1.0)


# --- velocity damper --------------------------------------------------------------------------


class _LinearArm:
    """Stand-in kinematics: region endpoints move linearly with q (a(q) = a0 + Aa q).

    The linear Jacobian of the axis point a + t (b - a) is then exactly (1 - t) Aa + t Ab.
    """

    def __init__(self, rng, k=5, n=N):
        self.a0 = rng.uniform(-0.5, 0.5, (k, 3))
        self.b0 = self.a0 + rng.uniform(-0.3, 0.3, (k, 3))
        self.b0[0] = self.a0[0]  # one sphere region
        self.Aa = rng.normal(size=(k, 3, n)) * 0.2
        self.Ab = rng.normal(size=(k, 3, n)) * 0.2
        self.Ab[0] = self.Aa[0]
        self.radius = np.full(k, 0.05)
        self.calls = 0

    def segments(self, q):
        return self.a0 + self.Aa @ q, self.b0 + self.Ab @ q

    def jacobians(self, k, t):
        self.calls += 1
        t = np.asarray(t)[:, None, None]
        return (1.0 - t) * self.Aa[k] + t * self.Ab[k]


def _scene(seed, m=6):
    rng = np.random.default_rng(seed)
    arm = _LinearArm(rng)
    obstacles = ObstacleSet.from_points(
        rng.uniform(-0.7, 0.7, (m, 3)),
        velocity_m_s=rng.normal(size=(m, 3)) * 0.3,
        radius_m=0.02,
    )
    return rng, arm, obstacles


def test_damper_rows_predict_the_finite_difference_distance_rate():
    for seed in range(5):
        rng, arm, obstacles = _scene(seed)
        q = rng.normal(size=N) * 0.3
        dist = region_distances(*arm.segments(q), arm.radius, obstacles)
        params = DamperParams(xi_m_s=0.4, d_safe_m=0.02, r_eff_m=10.0)  # every pair gets a row
        rows = velocity_damper(dist, obstacles, arm.jacobians, params)
        G, h = rows.constraint.G, rows.constraint.h
        assert rows.n_active == dist.dist_m.size
        kk, jj = rows.pairs.T
        for _ in range(5):
            dq = rng.normal(size=N)
            step = 1e-7
            moved = ObstacleSet.from_points(
                obstacles.position_m + step * obstacles.velocity_m_s, radius_m=0.02
            )
            d_next = region_distances(*arm.segments(q + step * dq), arm.radius, moved).dist_m
            d_dot = ((d_next - dist.dist_m) / step)[kk, jj]
            # G dq <= h  <=>  d_dot >= -xi (d - d_s) / (r_eff - d_s)
            bound = -0.4 * (rows.dist_m - 0.02) / (10.0 - 0.02)
            np.testing.assert_allclose(h - G @ dq, d_dot - bound, atol=1e-5)


def test_damper_sign_an_approaching_robot_point_is_limited():
    # one sphere region at the origin moving along +x (dq[0]); obstacle point at x = 0.2
    a = np.zeros((1, 3))
    obstacles = ObstacleSet.from_points([[0.2, 0.0, 0.0]])
    dist = region_distances(a, a, 0.0, obstacles)

    def jacobians(k, t):
        J = np.zeros((len(k), 3, 2))
        J[:, 0, 0] = 1.0
        return J

    rows = velocity_damper(
        dist, obstacles, jacobians, DamperParams(xi_m_s=1.0, d_safe_m=0.0, r_eff_m=0.4)
    )
    G, h = rows.constraint.G, rows.constraint.h
    # normal points from the obstacle to the robot: -x; moving towards it (+x) shrinks d
    np.testing.assert_allclose(G, [[1.0, 0.0]])
    np.testing.assert_allclose(h, [0.5])  # may approach at 1.0 * 0.2 / 0.4 m/s
    assert G @ [0.6, 0.0] > h and G @ [0.4, 0.0] <= h and G @ [-5.0, 0.0] <= h
    # an obstacle approaching at 0.3 m/s uses up that allowance
    moving = ObstacleSet.from_points([[0.2, 0.0, 0.0]], velocity_m_s=[-0.3, 0.0, 0.0])
    rows = velocity_damper(
        dist, moving, jacobians, DamperParams(xi_m_s=1.0, d_safe_m=0.0, r_eff_m=0.4)
    )
    np.testing.assert_allclose(rows.constraint.h, [0.2])


def test_only_pairs_inside_r_eff_cap_and_padding():
    rng, arm, obstacles = _scene(7, m=40)
    q = np.zeros(N)
    dist = region_distances(*arm.segments(q), arm.radius, obstacles)
    r_eff = np.where(rng.random(dist.dist_m.shape) < 0.5, 0.3, 0.1)
    inside = dist.dist_m < r_eff
    assert inside.sum() > 10

    rows = velocity_damper(dist, obstacles, arm.jacobians, DamperParams(r_eff_m=r_eff))
    assert rows.n_active == inside.sum() == len(rows.constraint)
    assert inside[rows.pairs[:, 0], rows.pairs[:, 1]].all()
    flat = rows.pairs[:, 0] * dist.dist_m.shape[1] + rows.pairs[:, 1]
    assert (np.diff(flat) > 0).all()  # stable order
    np.testing.assert_allclose(rows.r_eff_m, r_eff[inside].ravel())

    capped = velocity_damper(
        dist, obstacles, arm.jacobians, DamperParams(r_eff_m=r_eff, max_rows=5)
    )
    assert capped.n_active == 5
    np.testing.assert_allclose(np.sort(capped.dist_m), np.sort(dist.dist_m[inside])[:5])

    padded = velocity_damper(
        dist, obstacles, arm.jacobians, DamperParams(r_eff_m=r_eff, max_rows=200, pad=True)
    )
    G, h = padded.constraint.G, padded.constraint.h
    p = padded.n_active
    assert G.shape == (200, N) and p == inside.sum()
    np.testing.assert_allclose(G[:p], rows.constraint.G)
    np.testing.assert_allclose(h[:p], rows.constraint.h)
    np.testing.assert_array_equal(G[p:], 0.0)
    np.testing.assert_array_equal(h[p:], 1.0)


def test_no_close_pair_gives_an_empty_or_fully_padded_constraint():
    _, arm, _ = _scene(8)
    far = ObstacleSet.from_points([[10.0, 10.0, 10.0]])
    dist = region_distances(*arm.segments(np.zeros(N)), arm.radius, far)
    calls = arm.calls
    rows = velocity_damper(dist, far, arm.jacobians, DamperParams(), nq=N)
    assert arm.calls == calls  # no Jacobian needed
    assert rows.constraint.G.shape == (0, N) and rows.n_active == 0
    inferred = velocity_damper(dist, far, arm.jacobians, DamperParams())
    assert inferred.constraint.G.shape == (0, N)
    padded = velocity_damper(dist, far, arm.jacobians, DamperParams(max_rows=4, pad=True), nq=N)
    assert padded.constraint.G.shape == (4, N)
    np.testing.assert_array_equal(padded.constraint.h, 1.0)
    empty = ObstacleSet.empty()
    dist0 = region_distances(*arm.segments(np.zeros(N)), arm.radius, empty)
    assert velocity_damper(dist0, empty, arm.jacobians, DamperParams(), nq=N).n_active == 0


def test_damper_params_validation():
    with pytest.raises(ValueError, match="pad"):
        DamperParams(pad=True)
    with pytest.raises(ValueError, match="r_eff_m"):
        DamperParams(d_safe_m=0.3, r_eff_m=0.2)
    with pytest.raises(ValueError, match="xi_m_s"):
        DamperParams(xi_m_s=0.0)
    with pytest.raises(ValueError, match="max_rows"):
        DamperParams(max_rows=-1)


def _robot_distances(robot, q, obstacles, dt):
    """Distances at q with the obstacles advanced by their velocity for dt."""
    robot.update(q)
    moved = ObstacleSet.from_points(
        obstacles.position_m + dt * obstacles.velocity_m_s, radius_m=obstacles.radius_m
    )
    return region_distances(*robot.region_segments(), robot.region_radius_m, moved).dist_m


@pytest.mark.parametrize("name", ["iiwa14", "ur5"])
def test_damper_rows_on_a_real_robot_match_finite_differences(name):
    robot = load_robot(name)
    rng = np.random.default_rng(11)
    for _ in range(3):
        q = robot.q_home_rad + rng.uniform(-0.4, 0.4, robot.nq)
        robot.update(q)
        a, b = robot.region_segments()
        a, b = np.array(a), np.array(b)
        # obstacles scattered around the arm, moving
        centres = 0.5 * (a + b) + rng.normal(size=a.shape) * 0.15
        obstacles = ObstacleSet.from_points(
            centres, velocity_m_s=rng.normal(size=a.shape) * 0.2, radius_m=0.02
        )
        dist = region_distances(a, b, robot.region_radius_m, obstacles)
        params = DamperParams(xi_m_s=0.5, d_safe_m=0.03, r_eff_m=2.0)
        rows = velocity_damper(dist, obstacles, robot.region_point_jacobians, params)
        assert rows.n_active > 0
        G, h = rows.constraint.G, rows.constraint.h
        kk, jj = rows.pairs.T
        dq = rng.normal(size=robot.nq)
        step = 1e-6
        d_pm = [
            _robot_distances(robot, q + sign * step * dq, obstacles, sign * step)
            for sign in (1.0, -1.0)
        ]
        d_dot = ((d_pm[0] - d_pm[1]) / (2 * step))[kk, jj]
        bound = -0.5 * (rows.dist_m - 0.03) / (2.0 - 0.03)
        np.testing.assert_allclose(h - G @ dq, d_dot - bound, atol=1e-6)


def test_null_space_posture_acts_only_in_the_redundant_directions():
    from tasks.regularization import null_space_posture_objective

    rng = np.random.default_rng(11)
    J = rng.normal(size=(6, 7))
    q, q_home = rng.normal(size=7), rng.normal(size=7)
    obj = null_space_posture_objective(J, q, q_home, 0.5, 0.3)
    N = np.eye(7) - np.linalg.pinv(J) @ J
    target = 0.5 * (q_home - q)
    for _ in range(5):
        dq = rng.normal(size=7)
        expected = float(np.sum((0.3 * N @ (dq - target)) ** 2))
        assert obj.value(dq) == pytest.approx(expected, rel=1e-6, abs=1e-12)
    # No pull along any task direction: the gradient lies in the null space of J.
    for _ in range(5):
        dq = rng.normal(size=7)
        np.testing.assert_allclose(J @ (obj.H @ dq + obj.c), 0.0, atol=1e-7)
    # A square, full-rank Jacobian leaves no redundant direction: the term vanishes.
    square = null_space_posture_objective(rng.normal(size=(6, 6)), q[:6], q_home[:6], 0.5, 0.3)
    np.testing.assert_allclose(square.H, 0.0, atol=1e-6)
